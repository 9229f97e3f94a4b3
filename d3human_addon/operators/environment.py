"""Dependency installation and the environment check."""

import bpy

from .. import dependencies, preferences
from .base import HardenedOperator


class D3HUMAN_OT_install_dependencies(HardenedOperator):
    """Install torch and the other Python packages into the add-on's own folder"""

    bl_idname = "d3human.install_dependencies"
    bl_label = "Install Dependencies"

    @classmethod
    def poll(cls, context):
        if not bpy.app.online_access:
            cls.poll_message_set("Allow online access in Preferences > System to install")
            return False
        return True

    def run(self, context):
        site_dir = preferences.private_site_dir(create=True)
        result = dependencies.install(site_dir)
        if result.returncode != 0:
            tail = (result.stderr or result.stdout).strip().splitlines()[-3:]
            raise RuntimeError("pip failed: " + " | ".join(tail))
        missing = dependencies.missing_modules()
        if missing:
            raise RuntimeError("installed, but still missing: " + ", ".join(missing))
        self.report({'INFO'}, f"Dependencies installed into {site_dir}")
        return {'FINISHED'}


class D3HUMAN_OT_check_environment(HardenedOperator):
    """Report Python, torch, CUDA, the GPU and whether nvdiffrast is importable"""

    bl_idname = "d3human.check_environment"
    bl_label = "Check Environment"

    def run(self, context):
        lines = dependencies.environment_report()
        context.scene.d3human.environment_report = "\n".join(lines)
        for line in lines:
            self.report({'INFO'}, line)
        return {'FINISHED'}


CLASSES = (D3HUMAN_OT_install_dependencies, D3HUMAN_OT_check_environment)
