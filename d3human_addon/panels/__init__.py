"""The N-panel tab "Reconstruct" in the 3D viewport and its sub-panels."""

import bpy

from .. import dependencies

CATEGORY = "Reconstruct"


def draw_dependency_notice(layout) -> bool:
    """Draw the install prompt when dependencies are missing; True if they are."""
    missing = dependencies.missing_modules()
    if not missing:
        return False
    box = layout.box()
    box.label(text="Python packages missing: " + ", ".join(missing), icon='ERROR')
    box.operator("d3human.install_dependencies", icon='IMPORT')
    return True


def draw_not_built(layout, features: list[str]) -> None:
    col = layout.column(align=True)
    col.label(text="Not built yet in this version:", icon='INFO')
    for feature in features:
        col.label(text="  " + feature)


class _ReconstructPanel:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = CATEGORY


class D3HUMAN_PT_main(_ReconstructPanel, bpy.types.Panel):
    bl_idname = "D3HUMAN_PT_main"
    bl_label = "D3-Human"

    def draw(self, context):
        layout = self.layout
        if not draw_dependency_notice(layout):
            layout.label(text="Dependencies ready", icon='CHECKMARK')
        layout.operator("d3human.check_environment", icon='INFO')
        report = context.scene.d3human.environment_report
        if report:
            col = layout.column(align=True)
            for line in report.splitlines():
                col.label(text=line)


class D3HUMAN_PT_input(_ReconstructPanel, bpy.types.Panel):
    bl_idname = "D3HUMAN_PT_input"
    bl_label = "Input"
    bl_parent_id = "D3HUMAN_PT_main"

    def draw(self, context):
        layout = self.layout
        layout.prop(context.scene.d3human, "sequence_dir")
        draw_not_built(layout, ["video / image folder import", "mask, normal, camera and "
                                "motion import", "validation report"])


class D3HUMAN_PT_reconstruct(_ReconstructPanel, bpy.types.Panel):
    bl_idname = "D3HUMAN_PT_reconstruct"
    bl_label = "Reconstruct"
    bl_parent_id = "D3HUMAN_PT_main"

    def draw(self, context):
        draw_not_built(self.layout, ["template and detail reconstruction",
                                     "progress, cancel and resume"])


class D3HUMAN_PT_result(_ReconstructPanel, bpy.types.Panel):
    bl_idname = "D3HUMAN_PT_result"
    bl_label = "Result"
    bl_parent_id = "D3HUMAN_PT_main"

    def draw(self, context):
        layout = self.layout
        layout.prop(context.scene.d3human, "result_dir")
        draw_not_built(layout, ["rigged scene from a result folder"])


class D3HUMAN_PT_cloth_swap(_ReconstructPanel, bpy.types.Panel):
    bl_idname = "D3HUMAN_PT_cloth_swap"
    bl_label = "Cloth & Swap"
    bl_parent_id = "D3HUMAN_PT_main"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        draw_not_built(self.layout, ["cloth simulation set-up", "garment swap",
                                     "apply motion", "export (.glb, .fbx, Alembic)"])


CLASSES = (D3HUMAN_PT_main, D3HUMAN_PT_input, D3HUMAN_PT_reconstruct, D3HUMAN_PT_result,
           D3HUMAN_PT_cloth_swap)
