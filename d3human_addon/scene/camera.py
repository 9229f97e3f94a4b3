"""The input camera as a Blender camera, with the input video or frames as background.

Takes the parameter dicts of `core.render.camera.to_blender` (one per frame, or one for a
static camera), so the OpenCV <-> Blender conversion lives in exactly one place.
"""

from __future__ import annotations

import bpy
from mathutils import Matrix


def _apply_render_settings(scene, params: dict) -> None:
    render = scene.render
    render.resolution_x = params["resolution_x"]
    render.resolution_y = params["resolution_y"]
    render.resolution_percentage = params["resolution_percentage"]
    render.pixel_aspect_x = params["pixel_aspect_x"]
    render.pixel_aspect_y = params["pixel_aspect_y"]


def _apply_intrinsics(data, params: dict) -> None:
    data.type = params["type"]
    data.lens = params["lens"]
    data.sensor_width = params["sensor_width"]
    data.sensor_height = params["sensor_height"]
    data.sensor_fit = params["sensor_fit"]
    data.shift_x = params["shift_x"]
    data.shift_y = params["shift_y"]
    data.clip_start = params["clip_start"]
    data.clip_end = params["clip_end"]


def camera_object(name: str, per_frame: list[dict], collection, first_frame: int = 0):
    """A camera reproducing the OpenCV cameras; animated when there are several frames."""
    scene = bpy.context.scene
    data = bpy.data.cameras.new(name)
    obj = bpy.data.objects.new(name, data)
    collection.objects.link(obj)
    _apply_render_settings(scene, per_frame[0])
    _apply_intrinsics(data, per_frame[0])
    obj.matrix_world = Matrix(per_frame[0]["matrix_world"])
    scene.camera = obj
    if len(per_frame) > 1:
        for k, params in enumerate(per_frame):
            frame = first_frame + k
            _apply_intrinsics(data, params)
            obj.matrix_world = Matrix(params["matrix_world"])
            obj.rotation_mode = 'QUATERNION'
            obj.rotation_quaternion = obj.matrix_world.to_quaternion()
            obj.keyframe_insert("location", frame=frame)
            obj.keyframe_insert("rotation_quaternion", frame=frame)
            for prop in ("lens", "shift_x", "shift_y"):
                data.keyframe_insert(prop, frame=frame)
    return obj


def set_background(camera_obj, media_path: str, frame_count: int, first_frame: int = 0,
                   alpha: float = 0.5) -> None:
    """Show a video file (or the first image of a numbered sequence) behind the camera."""
    data = camera_obj.data
    data.show_background_images = True
    background = data.background_images.new()
    image = bpy.data.images.load(media_path, check_existing=True)
    image.source = 'MOVIE' if media_path.lower().endswith((".mp4", ".mov", ".avi")) \
        else 'SEQUENCE'
    background.image = image
    background.image_user.frame_duration = frame_count
    background.image_user.frame_start = first_frame
    background.image_user.use_auto_refresh = True
    background.alpha = alpha
    background.frame_method = 'FIT'

