"""Dependency installation and the environment check.

Install Dependencies runs pip in a `dependencies.DependencyInstall` background task (a
multi-GB download must not freeze Blender); `poll_install`, registered with
`bpy.app.timers` as `reconstruct.poll_job` is, mirrors its events into
`dependencies.INSTALL` on the main thread, which the panels and preferences draw (progress,
Cancel, and on failure pip's last lines and the log's path). Under `blender -b` it runs
synchronously.
"""

import os

import bpy

from .. import dependencies, preferences
from .base import HardenedOperator, log_dir

POLL_INTERVAL_S = 0.25
INSTALL_LOG_NAME = "install-dependencies.log"


def _redraw() -> None:
    """The preferences window and the 3D views both show the installation."""
    for window in getattr(bpy.context.window_manager, "windows", []):
        for area in window.screen.areas:
            if area.type in ('VIEW_3D', 'PREFERENCES'):
                area.tag_redraw()


def _finish(state) -> None:
    """After the task ended: make what it installed importable and say what is missing."""
    task = state.task
    state.task = None
    if task.error is not None:
        return
    dependencies.add_to_path(task.options.site_dir)
    missing = dependencies.missing_modules()
    if missing:
        state.error = "installed, but still missing: " + ", ".join(missing)
        state.log_tail = list(task.tail)


def poll_install():
    """Timer callback: drain the task's events; the next interval, or None when finished."""
    state = dependencies.INSTALL
    task = state.task
    if task is None:
        return None
    for event in task.drain():
        state.apply(event)
    if task.running:
        _redraw()
        return POLL_INTERVAL_S
    for event in task.drain():  # what came between the last drain and the thread's end
        state.apply(event)
    _finish(state)
    _redraw()
    return None


def start_install(task, synchronous: bool | None = None) -> None:
    """Run `task` (a DependencyInstall) in a background thread, or right now when
    `synchronous` (the default under `blender -b`, where no timer would ever fire)."""
    state = dependencies.INSTALL
    state.reset(task)
    if bpy.app.background if synchronous is None else synchronous:
        try:
            task.run()  # raises what the task raised, after emitting its events
        finally:
            for event in task.drain():
                state.apply(event)
            _finish(state)
        return
    task.start()
    if not bpy.app.timers.is_registered(poll_install):
        bpy.app.timers.register(poll_install, first_interval=POLL_INTERVAL_S)


class D3HUMAN_OT_install_dependencies(HardenedOperator):
    """Install the Python packages Blender lacks (torch and others) into the add-on's own
    folder, in the background; Blender's own packages are never replaced"""

    bl_idname = "d3human.install_dependencies"
    bl_label = "Install Dependencies"

    @classmethod
    def poll(cls, context):
        if not bpy.app.online_access:
            cls.poll_message_set("Allow online access in Preferences > System to install")
            return False
        if dependencies.INSTALL.running:
            cls.poll_message_set("The installation is already running")
            return False
        return True

    def run(self, context):
        site_dir = preferences.private_site_dir(create=True)
        log_path = os.path.join(log_dir(), INSTALL_LOG_NAME)
        start_install(dependencies.DependencyInstall(
            dependencies.InstallOptions(site_dir=site_dir, log_path=log_path)))
        state = dependencies.INSTALL
        if state.running:
            self.report({'INFO'}, f"Installing dependencies into {site_dir} (log: {log_path})")
        elif state.error:
            raise RuntimeError(state.error)
        else:
            self.report({'INFO'}, f"Dependencies installed into {site_dir}")
        return {'FINISHED'}


class D3HUMAN_OT_cancel_install_dependencies(HardenedOperator):
    """Stop the running installation (pip is stopped; packages it finished stay)"""

    bl_idname = "d3human.cancel_install_dependencies"
    bl_label = "Cancel Installation"

    @classmethod
    def poll(cls, context):
        return dependencies.INSTALL.running

    def run(self, context):
        dependencies.INSTALL.task.cancel()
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


CLASSES = (D3HUMAN_OT_install_dependencies, D3HUMAN_OT_cancel_install_dependencies,
           D3HUMAN_OT_check_environment)
