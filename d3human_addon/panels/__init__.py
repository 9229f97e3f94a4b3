"""The N-panel tab "Reconstruct" in the 3D viewport and its sub-panels."""

import bpy

from .. import dependencies
from .previews import result_preview

CATEGORY = "Reconstruct"


def draw_install_state(layout) -> None:
    """The running installation (progress, Cancel), or how the last one ended: on failure
    pip's last lines and where its full log is."""
    state = dependencies.INSTALL
    if state.running:
        factor = state.step / state.total if state.total else 0.0
        layout.progress(factor=factor, type='BAR', text=state.message or "installing")
        layout.operator("d3human.cancel_install_dependencies", icon='CANCEL')
        return
    if state.error:
        col = layout.column(align=True)
        col.label(text=state.error, icon='ERROR')
        for line in state.log_tail:
            col.label(text=line)
        if state.log_path:
            col.label(text="Full log: " + state.log_path)
    elif state.message:
        layout.label(text=state.message, icon='INFO')


def draw_dependency_notice(layout) -> bool:
    """Draw the install prompt (and the installation's state) when dependencies are
    missing; True if they are."""
    missing = dependencies.missing_modules()
    if not missing:
        return False
    box = layout.box()
    box.label(text="Python packages missing: " + ", ".join(missing), icon='ERROR')
    if not dependencies.INSTALL.running:
        box.operator("d3human.install_dependencies", icon='IMPORT')
    draw_install_state(box)
    return True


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


def _draw_job(layout, settings, with_cancel: bool = False) -> None:
    """Progress bar, losses or stage message, status and error of the running/last job."""
    if settings.job_running and settings.job_total:
        eta = f", {settings.job_eta_s:.0f} s left" if settings.job_eta_s else ""
        layout.progress(factor=settings.job_step / settings.job_total, type='BAR',
                        text=f"{settings.job_stage} {settings.job_step}/"
                             f"{settings.job_total}{eta}")
        if with_cancel:
            layout.operator("d3human.cancel_reconstruction", icon='CANCEL')
    if settings.job_losses:
        layout.label(text=settings.job_losses)
    if settings.job_status:
        layout.label(text=settings.job_status, icon='ERROR' if settings.job_error else 'INFO')
    if settings.job_error:
        layout.label(text=settings.job_error)


class D3HUMAN_PT_input(_ReconstructPanel, bpy.types.Panel):
    bl_idname = "D3HUMAN_PT_input"
    bl_label = "Input"
    bl_parent_id = "D3HUMAN_PT_main"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.d3human
        layout.prop(settings, "sequence_dir")
        col = layout.column(align=True)
        col.operator("d3human.prepare_video", icon='SHADERFX')
        if settings.job_stage == "prepare":
            _draw_job(col, settings, with_cancel=True)
        col.separator()
        col.operator("d3human.import_video", icon='FILE_MOVIE')
        for kind, text, icon in (("masks", "SAM2 Masks", 'MOD_MASK'),
                                 ("labels", "Label Maps", 'IMAGE_DATA'),
                                 ("normals", "Normals", 'NORMALS_FACE'),
                                 ("camera-json", "Camera", 'CAMERA_DATA'),
                                 ("motion", "Motion", 'ARMATURE_DATA')):
            col.operator("d3human.import_part", text="Import " + text, icon=icon).kind = kind
        layout.operator("d3human.validate_sequence", icon='CHECKMARK')
        if settings.validation_report:
            box = layout.box()
            box.label(text="Valid" if settings.sequence_valid else "Errors:",
                      icon='CHECKMARK' if settings.sequence_valid else 'ERROR')
            for line in settings.validation_report.splitlines()[:20]:
                box.label(text=line)


class D3HUMAN_PT_reconstruct(_ReconstructPanel, bpy.types.Panel):
    bl_idname = "D3HUMAN_PT_reconstruct"
    bl_label = "Reconstruct"
    bl_parent_id = "D3HUMAN_PT_main"

    def draw(self, context):
        import os

        layout = self.layout
        settings = context.scene.d3human
        layout.prop(settings, "result_dir")
        layout.prop(settings, "profile")
        layout.prop(settings, "device")
        layout.row(align=True).prop(settings, "stages", expand=True)
        col = layout.column(align=True)
        for name in ("template_steps", "detail_steps", "resolution", "grid_cell"):
            col.prop(settings, name)
        layout.prop(settings, "overrides")
        result = bpy.path.abspath(settings.result_dir)
        resumable = bool(result) and os.path.isdir(result) and any(
            name.startswith("checkpoint_") for name in os.listdir(result))
        row = layout.row(align=True)
        row.operator("d3human.reconstruct", text="Resume" if resumable else "Reconstruct",
                     icon='PLAY')
        row.operator("d3human.cancel_reconstruction", icon='CANCEL')
        if settings.job_stage not in ("prepare", "build"):  # shown in their own panels
            _draw_job(layout, settings)
        image = bpy.data.images.get(os.path.basename(settings.job_preview)) \
            if settings.job_preview else None
        if image is not None and image.preview is not None:
            layout.template_icon(icon_value=image.preview.icon_id, scale=8.0)


class D3HUMAN_PT_result(_ReconstructPanel, bpy.types.Panel):
    bl_idname = "D3HUMAN_PT_result"
    bl_label = "Result"
    bl_parent_id = "D3HUMAN_PT_main"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.d3human
        layout.prop(settings, "result_dir")
        preview = result_preview(bpy.path.abspath(settings.result_dir))
        if preview is not None and preview.icon_id:
            layout.template_icon(icon_value=preview.icon_id, scale=8.0)
        layout.prop(settings, "texture_size")
        layout.prop(settings, "triangles")
        layout.prop(settings, "rig")
        layout.operator("d3human.build_scene", icon='OUTLINER_OB_ARMATURE')
        if settings.job_stage == "build":
            _draw_job(layout, settings, with_cancel=True)


class D3HUMAN_PT_cloth_swap(_ReconstructPanel, bpy.types.Panel):
    bl_idname = "D3HUMAN_PT_cloth_swap"
    bl_label = "Cloth & Swap"
    bl_parent_id = "D3HUMAN_PT_main"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        layout.operator("d3human.prepare_cloth", icon='MOD_CLOTH')
        layout.operator("d3human.swap_garment", icon='MOD_CLOTH')
        layout.operator("d3human.apply_motion", icon='ARMATURE_DATA')
        _draw_bone_map(layout.box(), context.scene.d3human)


class D3HUMAN_PT_export(_ReconstructPanel, bpy.types.Panel):
    bl_idname = "D3HUMAN_PT_export"
    bl_label = "Export"
    bl_parent_id = "D3HUMAN_PT_main"

    def draw(self, context):
        self.layout.operator("d3human.export", icon='EXPORT')


def _draw_bone_map(layout, settings) -> None:
    layout.label(text="BVH Bone Map", icon='GROUP_BONE')
    if len(settings.bone_map):
        row = layout.row()
        row.template_list("D3HUMAN_UL_bone_map", "", settings, "bone_map", settings,
                          "bone_map_index", rows=4)
        col = row.column(align=True)
        col.operator("d3human.bone_map", text="", icon='ADD').action = 'ADD'
        col.operator("d3human.bone_map", text="", icon='REMOVE').action = 'REMOVE'
    else:
        layout.label(text="Default: CMU / Mixamo joint names")
    row = layout.row(align=True)
    row.operator("d3human.bone_map", text="Load Defaults").action = 'DEFAULTS'
    row.operator("d3human.bone_map_from_bvh", icon='FILEBROWSER')


def _bone_map_armature(context):
    """The armature whose bones the map's targets are picked from: the active
    reconstruction's (its armature or a mesh bound to it), else the scene's only one."""
    from ..scene.build import ROLE

    active = context.active_object
    for obj in (active, active.parent if active is not None else None):
        if obj is not None and obj.get(ROLE) == "armature":
            return obj
    rigs = [o for o in context.scene.objects if o.get(ROLE) == "armature"]
    return rigs[0] if len(rigs) == 1 else None


class D3HUMAN_UL_bone_map(bpy.types.UIList):
    """BVH joint -> body bone rows; the bone is picked among the reconstruction's bones"""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname,
                  index=0):
        row = layout.row(align=True)
        row.prop(item, "source", text="", emboss=False, icon='BONE_DATA')
        rig = _bone_map_armature(context)
        if rig is not None:
            row.prop_search(item, "target", rig.data, "bones", text="")
        else:
            row.prop(item, "target", text="")


# Registration order is the panels' order: the workflow's.
CLASSES = (D3HUMAN_PT_main, D3HUMAN_PT_input, D3HUMAN_PT_reconstruct, D3HUMAN_PT_result,
           D3HUMAN_PT_cloth_swap, D3HUMAN_PT_export, D3HUMAN_UL_bone_map)
