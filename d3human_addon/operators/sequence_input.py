"""Input: import a video or frames, masks, normals, camera and motion into the scene's
sequence folder (through core.io.importers), and validate it.

Every import ends with a validation, so the panel always shows the current report and
Reconstruct stays disabled until the folder is clean.
"""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from .base import HardenedOperator


def refresh_validation(settings) -> bool:
    """Validate the scene's sequence folder and store the report on the scene."""
    from ..core.io.sequence import validate

    report = validate(bpy.path.abspath(settings.sequence_dir))
    settings.validation_report = report.format_text()
    settings.sequence_valid = report.ok
    return report.ok


def _frame_range(text: str):
    from ..core.io.import_common import FrameRange

    return FrameRange.parse(text) if text.strip() else None


class _SequenceOperator(HardenedOperator):
    @classmethod
    def poll(cls, context):
        if not context.scene.d3human.sequence_dir:
            cls.poll_message_set("Set the sequence folder first")
            return False
        return True


class D3HUMAN_OT_validate_sequence(_SequenceOperator):
    """Check the sequence folder and list every problem found"""

    bl_idname = "d3human.validate_sequence"
    bl_label = "Validate"

    def run(self, context):
        ok = refresh_validation(context.scene.d3human)
        self.report({'INFO'} if ok else {'WARNING'},
                    "Sequence is valid" if ok else "Sequence has errors (see Input panel)")
        return {'FINISHED'}


class D3HUMAN_OT_import_video(HardenedOperator, ImportHelper):
    """Create the sequence folder from a video file or from a folder of frames"""

    bl_idname = "d3human.import_video"
    bl_label = "Import Video or Frames"

    filter_glob: StringProperty(default="*.mp4;*.mov;*.avi;*.mkv;*.png;*.jpg",
                                options={'HIDDEN'})
    frames: StringProperty(name="Frames", description="START:STOP:STEP, empty for all",
                           default="")
    resolution: IntProperty(name="Long Side", description="Resize so the longer side has "
                            "this many pixels (0 keeps the size)", default=0, min=0)
    fov: FloatProperty(name="Field of View", description="Assumed horizontal field of view "
                       "of an uncalibrated camera, degrees", default=60.0, min=1, max=170)
    overwrite: BoolProperty(name="Overwrite", default=False)

    @classmethod
    def poll(cls, context):
        if not context.scene.d3human.sequence_dir:
            cls.poll_message_set("Set the sequence folder (the output) first")
            return False
        return True

    def run(self, context):
        import os

        from ..core.io import importers

        settings = context.scene.d3human
        src = bpy.path.abspath(self.filepath)
        importer = importers.import_images if os.path.isdir(src) or src.lower().endswith(
            (".png", ".jpg", ".jpeg")) else importers.import_video
        if importer is importers.import_images and not os.path.isdir(src):
            src = os.path.dirname(src)
        importer(src, bpy.path.abspath(settings.sequence_dir), frames=_frame_range(self.frames),
                 resolution=self.resolution or None, fov=self.fov, overwrite=self.overwrite)
        refresh_validation(settings)
        return {'FINISHED'}


class D3HUMAN_OT_import_part(_SequenceOperator):
    """Add masks, normals, camera or motion to the sequence folder"""

    bl_idname = "d3human.import_part"
    bl_label = "Import Part"

    kind: EnumProperty(name="Kind", items=[
        ("masks", "SAM2 Masks", "Folder holding masks_full/, masks_cloth/, masks_body/"),
        ("labels", "Label Maps", "Folder of 0/1/2 label images"),
        ("normals", "Normals", "Folder of normal maps"),
        ("camera-json", "Camera JSON", "fx, fy, cx, cy and optional extrinsics"),
        ("motion", "Motion", "motion.npz with body-model parameters")])
    filepath: StringProperty(name="Source", subtype='FILE_PATH')
    directory: StringProperty(name="Folder", subtype='DIR_PATH')
    space: EnumProperty(name="Normal Space", items=[("camera", "Camera", ""),
                                                   ("world", "World", "")])
    overwrite: BoolProperty(name="Overwrite", default=False)

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def run(self, context):
        from ..core.io import importers

        settings = context.scene.d3human
        seq = bpy.path.abspath(settings.sequence_dir)
        src = bpy.path.abspath(self.directory if self.kind in ("masks", "labels", "normals")
                               and self.directory else self.filepath)
        if self.kind == "masks":
            folders = importers.find_mask_folders(src)
            importers.import_masks(seq, overwrite=self.overwrite, **folders)
        elif self.kind == "labels":
            importers.import_labels(seq, src, overwrite=self.overwrite)
        elif self.kind == "normals":
            importers.import_normals(seq, src, space=self.space, overwrite=self.overwrite)
        elif self.kind == "camera-json":
            importers.import_camera_json(seq, src, overwrite=self.overwrite)
        else:
            importers.import_motion(seq, src, overwrite=self.overwrite)
        refresh_validation(settings)
        return {'FINISHED'}


def _prepared(settings, event) -> None:
    """A finished prepare: its folder becomes the scene's sequence, validated."""
    settings.sequence_dir = event.path
    refresh_validation(settings)


class D3HUMAN_OT_prepare_video(HardenedOperator, ImportHelper):
    """Build the whole sequence folder from a raw video: frames, person and clothing masks,
    an assumed camera and a body fit (runs in the background; Cancel stops it)"""

    bl_idname = "d3human.prepare_video"
    bl_label = "Prepare from Video"

    filter_glob: StringProperty(default="*.mp4;*.mov;*.avi;*.mkv;*.webm", options={'HIDDEN'})
    frames: StringProperty(name="Frames", description="START:STOP:STEP, empty for all",
                           default="")
    resolution: IntProperty(name="Long Side", description="Longer image side in pixels "
                            "(0: the video's, at most 512)", default=0, min=0)
    fov: FloatProperty(name="Field of View", description="Field of view of the camera "
                       "across the longer image side, degrees", default=60.0, min=1, max=170)
    drop_flagged: BoolProperty(name="Drop Flagged Frames", default=False,
                               description="Leave out the frames the quality report flags "
                               "instead of failing or keeping them")
    overwrite: BoolProperty(name="Overwrite", default=False)

    @classmethod
    def poll(cls, context):
        from .reconstruct import running_job

        if running_job() is not None:
            cls.poll_message_set("A job is already running")
            return False
        if not context.scene.d3human.sequence_dir:
            cls.poll_message_set("Set the sequence folder (the output) first")
            return False
        return True

    def run(self, context):
        from ..core.prepare import PrepareSettings
        from ..core.prepare.job import PrepareJob
        from .reconstruct import start_job

        frames = _frame_range(self.frames)
        settings = PrepareSettings(
            fov_deg=self.fov, resolution=self.resolution or None,
            frames=(frames.start, frames.stop, frames.step) if frames else (0, None, 1),
            drop_flagged=self.drop_flagged)
        job = PrepareJob(bpy.path.abspath(self.filepath),
                         bpy.path.abspath(context.scene.d3human.sequence_dir), settings,
                         overwrite=self.overwrite)
        start_job(job, context.scene, on_done=_prepared)
        return {'FINISHED'}


CLASSES = (D3HUMAN_OT_validate_sequence, D3HUMAN_OT_import_video, D3HUMAN_OT_prepare_video,
           D3HUMAN_OT_import_part)
