"""Simulate the loose pieces of a synthetic sequence (core.synth.dynamics.ClothSimSpec).

One empty scene, solver frame m = Blender frame m + 1:
- the body: a mesh whose vertices a Mesh Cache modifier (PC2 file) sets at every frame,
  then a Collision modifier. Blender's collider keeps the previous and current evaluated
  positions and moves linearly between them over a frame's sub-steps, which is what a
  mesh deformed frame by frame needs (no handler writing vertices, no rigid object);
- each piece: a mesh driven the same way by its skinned track, then a Cloth modifier. The
  cloth starts from (and keeps as its rest shape) the frame-1 input; vertices of the pin
  group with weight 1 are moved with the input, lower weights pull towards it with goal
  springs, weight 0 is free;
- the speed multiplier, steps per frame and air damping are keyframed (constant): heavily
  damped settling frames first, then the motion's sub-frames with the cloth kind's
  damping. Frames are stepped in order with `frame_set` and the evaluated cloth is read at
  the sequence's frames.

bpy only; numpy at module level, no torch.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import bpy
import numpy as np

from . import objects as scene_objects
from .cloth import apply_preset

PIN_GROUP = "synth_pin"


def _driven_mesh(name: str, faces: np.ndarray, frames: np.ndarray, collection, folder: Path):
    """A mesh object whose vertices follow `frames` (M, V, 3): frame m at Blender frame m+1."""
    from ..core.io.pc2 import write_pc2

    obj = scene_objects.mesh_object(name, frames[0], faces, collection)
    path = folder / f"{name}.pc2"
    write_pc2(path, frames)
    modifier = scene_objects.add_mesh_cache(obj, str(path), first_frame=1)
    modifier.interpolation = 'NONE'
    return obj


def _pin_group(obj, weights: np.ndarray) -> None:
    group = obj.vertex_groups.new(name=PIN_GROUP)
    # One call per distinct weight; 1/1024 steps keep the count small (weight 1 stays exact).
    quantized = np.round(np.asarray(weights, np.float64) * 1024).astype(np.int64)
    for value in np.unique(quantized[quantized > 0]):
        group.add(np.flatnonzero(quantized == value).tolist(), float(value) / 1024, 'REPLACE')


def _cloth(obj, piece, spec):
    modifier = obj.modifiers.new("Cloth", 'CLOTH')
    s = modifier.settings
    apply_preset(s, piece.preset)
    s.vertex_group_mass = PIN_GROUP
    s.pin_stiffness = 1.0
    collision = modifier.collision_settings
    collision.use_collision = True
    collision.distance_min = spec.solver.distance_min
    collision.collision_quality = spec.solver.collision_quality
    collision.use_self_collision = False
    cache = modifier.point_cache
    cache.frame_start, cache.frame_end = 1, len(spec.collider_frames)
    # The step into Blender frame f reads the settings at f: settling steps go into frames
    # 2..S+1, the motion's from S+2 on.
    _keyframe(s, 1, time_scale=spec.settle_speed, quality=spec.settle_quality,
              air_damping=spec.solver.settle_air_damping)
    _keyframe(s, spec.settle_frames + 2, time_scale=spec.motion_speed, quality=spec.quality,
              air_damping=piece.preset.air_damping)
    _hold_keyframes(obj)
    return modifier


def _keyframe(settings, frame: int, **values) -> None:
    """Keyframes of cloth settings at `frame` (made constant by `_hold_keyframes`)."""
    for name, value in values.items():
        setattr(settings, name, value)
        settings.keyframe_insert(name, frame=frame)


def _hold_keyframes(obj) -> None:
    """Constant interpolation on every keyframe of obj: a setting keeps its value until
    the next key (Blender's default Bezier would ease the speed between the phases)."""
    from bpy_extras import anim_utils

    animation = obj.animation_data
    bag = anim_utils.action_get_channelbag_for_slot(animation.action, animation.action_slot)
    for curve in bag.fcurves:
        for key in curve.keyframe_points:
            key.interpolation = 'CONSTANT'


def _read(obj, depsgraph) -> np.ndarray:
    evaluated = obj.evaluated_get(depsgraph)
    co = np.empty(len(evaluated.data.vertices) * 3, np.float32)
    evaluated.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def simulate_cloth(spec, progress=None) -> list[np.ndarray]:
    """Run the simulation of `spec` (a core.synth.dynamics.ClothSimSpec).

    Args:
        progress: optional callable(solver_frame, solver_frame_count).
    Returns:
        per spec piece, (N, C, 3) float32 world positions (metres) at spec.output_frames.
    """
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    scene = bpy.context.scene
    scene.use_gravity = True
    scene.gravity = (0.0, 0.0, -9.81)
    count = len(spec.collider_frames)
    scene.frame_start, scene.frame_end = 1, count
    folder = Path(tempfile.mkdtemp(prefix="d3human-sim-"))
    try:
        collection = scene_objects.ensure_collection("D3HumanSim")
        body = _driven_mesh("Body", spec.collider_faces, spec.collider_frames, collection,
                            folder)
        body.modifiers.new("Collision", 'COLLISION')
        body.collision.thickness_outer = spec.solver.body_thickness
        body.collision.cloth_friction = spec.solver.friction
        # Single-sided: a cloth vertex found behind the skin is pushed out along its normal.
        body.collision.use_culling = True
        cloths = []
        for k, piece in enumerate(spec.pieces):
            obj = _driven_mesh(f"Cloth{k}", piece.faces, piece.frames, collection, folder)
            _pin_group(obj, piece.pin_weights)
            _cloth(obj, piece, spec)
            cloths.append(obj)
        wanted = {int(m): i for i, m in enumerate(spec.output_frames)}
        out = [np.empty((len(wanted),) + piece.frames.shape[1:], np.float32)
               for piece in spec.pieces]
        for m in range(count):
            scene.frame_set(m + 1)
            if m in wanted:
                depsgraph = bpy.context.evaluated_depsgraph_get()
                for obj, frames in zip(cloths, out):
                    frames[wanted[m]] = _read(obj, depsgraph)
            if progress is not None:
                progress(m, count)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    return out
