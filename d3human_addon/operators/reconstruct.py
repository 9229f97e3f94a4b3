"""Reconstruct, cancel and resume, over core.recon's Job.

The Job runs in a background thread; `poll_job`, registered with `bpy.app.timers`, drains
its events on the main thread (the only thread that touches bpy), mirrors them into the
scene's settings and redraws the panel. In background mode (`blender -b`) the operator runs
the job synchronously instead.
"""

from __future__ import annotations

import bpy

from .base import HardenedOperator

POLL_INTERVAL_S = 0.25

# The running job lives here, not on the scene: bpy properties cannot hold Python objects.
# One job at a time (a reconstruction or a prepare); `on_done` is what its "done" updates.
_state = {"job": None, "on_done": None}


def _settings(scene=None):
    return (scene or bpy.context.scene).d3human


def _result_done(settings, event) -> None:
    settings.result_dir = event.path


def apply_event(settings, event, on_done=None) -> None:
    """Mirror one Job event into the scene settings the panel draws; `on_done(settings,
    event)` handles "done" (default: the result folder becomes the scene's)."""
    if event.kind == "progress":
        settings.job_stage = event.stage
        settings.job_step, settings.job_total = event.step, event.total
        settings.job_eta_s = event.eta_s or 0.0
        settings.job_losses = (event.message if not event.losses else
                               "  ".join(f"{k} {v:.4g}" for k, v in event.losses.items()))
    elif event.kind == "preview" and event.path:
        settings.job_preview = event.path
        image = bpy.data.images.load(event.path, check_existing=True)
        image.reload()
    elif event.kind == "stage_done":
        settings.job_status = f"stage '{event.stage}' done"
    elif event.kind == "done":
        settings.job_status = "done" + (f": {event.message}" if event.message else "")
        (on_done or _result_done)(settings, event)
    elif event.kind == "cancelled":
        settings.job_status = ("cancelled: nothing was built" if settings.job_stage == "build"
                               else "cancelled (checkpoint kept; Resume continues)")
    elif event.kind == "error":
        settings.job_status = "error"
        settings.job_error = event.message.splitlines()[0] if event.message else "error"


def _redraw() -> None:
    for window in getattr(bpy.context.window_manager, "windows", []):
        for area in window.screen.areas:
            if area.type == 'VIEW_3D':
                area.tag_redraw()


def poll_job():
    """Timer callback: drain events; returns the next interval, or None when finished."""
    job = _state["job"]
    if job is None:
        return None
    settings = _settings()
    for event in job.drain():
        apply_event(settings, event, _state["on_done"])
    running = job.running
    settings.job_running = running
    _redraw()
    if not running:
        _state["job"] = None
        return None
    return POLL_INTERVAL_S


def start_job(job, scene=None, synchronous: bool | None = None, on_done=None) -> None:
    """Run `job` (a core `BackgroundTask`: reconstruction Job or PrepareJob) in a background
    thread, or right now when `synchronous` (the default under `blender -b`, where no timer
    would ever fire). `on_done(settings, event)`: see `apply_event`."""
    settings = _settings(scene)
    settings.job_error = ""
    settings.job_status = "running"
    settings.job_losses = ""
    settings.job_step = 0
    if bpy.app.background if synchronous is None else synchronous:
        try:
            job.run()  # raises what the job raised, after emitting its events
        finally:
            for event in job.drain():
                apply_event(settings, event, on_done)
            settings.job_running = False
        return
    _state["on_done"] = on_done
    _state["job"] = job.start()
    settings.job_running = True
    if not bpy.app.timers.is_registered(poll_job):
        bpy.app.timers.register(poll_job, first_interval=POLL_INTERVAL_S)


def running_job():
    return _state["job"]


def setting_overrides(settings) -> list[str]:
    """The panel's settings as `--set` strings: its fields (0 keeps the profile's value),
    then the free-text ones, which win."""
    fields = [("steps", settings.template_steps), ("detail.steps", settings.detail_steps),
              ("resolution", settings.resolution),  # stage 2 follows stage 1's
              ("grid.cell", round(settings.grid_cell, 6))]
    return [f"{key}={value}" for key, value in fields if value] + settings.overrides.split()


def request_from_scene(scene):
    """The ReconstructRequest of the panel: the scene's folders, profile, stages, settings
    and device (its "Preferences" choice defers to the add-on's), and the add-on preferences'
    body-model file for the sequence's model, MobileNetV2 weights and cache folder."""
    from ..core.config import merge_overrides
    from ..core.io.sequence import Sequence
    from ..core.recon.request import ReconstructRequest
    from ..preferences import get_preferences

    settings = scene.d3human
    prefs = get_preferences()
    sequence = bpy.path.abspath(settings.sequence_dir)

    def preference_path(value: str) -> str | None:
        return bpy.path.abspath(value) if prefs and value else None

    body_model = Sequence(sequence).body_model
    return ReconstructRequest(
        sequence=sequence, out=bpy.path.abspath(settings.result_dir), profile=settings.profile,
        stages=[stage for stage in ("template", "detail") if stage in settings.stages],
        overrides=merge_overrides(setting_overrides(settings)),
        device=(prefs.device if prefs else "auto") if settings.device == 'PREFERENCES'
        else settings.device,
        body_model_path=preference_path(prefs and prefs.body_model_path(body_model)),
        perceptual_weights=preference_path(prefs and prefs.perceptual_weights),
        cache_dir=preference_path(prefs and prefs.cache_dir))


class D3HUMAN_OT_reconstruct(HardenedOperator):
    """Reconstruct clothing and body from the sequence folder (resumes a cancelled run)"""

    bl_idname = "d3human.reconstruct"
    bl_label = "Reconstruct"

    @classmethod
    def poll(cls, context):
        settings = context.scene.d3human
        if running_job() is not None:
            cls.poll_message_set("A job is already running")
            return False
        if not settings.sequence_dir or not settings.result_dir:
            cls.poll_message_set("Set the sequence and result folders first")
            return False
        if not settings.sequence_valid:
            cls.poll_message_set("Validate the sequence first (errors are listed in Input)")
            return False
        return True

    def run(self, context):
        from .. import dependencies

        if not dependencies.available():
            raise RuntimeError("missing Python packages: "
                               + ", ".join(dependencies.missing_modules()))
        from ..core.recon.request import make_job

        start_job(make_job(request_from_scene(context.scene)), context.scene)
        return {'FINISHED'}


class D3HUMAN_OT_cancel_reconstruction(HardenedOperator):
    """Stop the running job after the current step (a reconstruction keeps its checkpoint;
    a prepare leaves no partial sequence folder)"""

    bl_idname = "d3human.cancel_reconstruction"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context):
        return running_job() is not None

    def run(self, context):
        running_job().cancel()
        return {'FINISHED'}


CLASSES = (D3HUMAN_OT_reconstruct, D3HUMAN_OT_cancel_reconstruction)
