"""Apply another motion to a built reconstruction: a motion.npz (same body model), the
motion of another result folder, or a BVH file through Blender's own BVH importer and the
bone map of `core.body.retarget`.
"""

from __future__ import annotations

import os

import bpy
import numpy as np

from . import armature


def _world(obj, matrices: np.ndarray) -> np.ndarray:
    return np.array(obj.matrix_world) @ matrices


def _heads_and_dirs(rig, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    rest = _world(rig, armature.rest_matrices(rig, names))
    return rest[:, :3, 3], rest[:, :3, 1]


def bvh_transforms(source_rig, target_rig, bone_names: list[str], parents: np.ndarray,
                   bone_map: dict[str, str] | None = None) -> np.ndarray:
    """Canonical -> posed transforms (N, J, 4, 4) of `target_rig`'s bones following the
    animated `source_rig` (e.g. an imported BVH) over its action's frame range."""
    from ..core.body.retarget import (ANNY_BONE_MAP, frame_from, normalized_bvh_name,
                                      retarget)

    bone_map = bone_map or ANNY_BONE_MAP
    source_names = {normalized_bvh_name(b.name): b.name for b in source_rig.data.bones}
    pairs = [(source_names[s], bone_names.index(t)) for s, t in bone_map.items()
             if s in source_names and t in bone_names]
    required = ("Hips", "Neck", "LeftUpLeg", "RightUpLeg", "LeftFoot")
    missing = [name for name in required if name not in source_names]
    if missing or not pairs or normalized_bvh_name(pairs[0][0]) != "Hips":
        raise ValueError(f"{source_rig.name}: needs the joints {', '.join(missing)} (has "
                         f"{', '.join(list(source_names)[:8])} ...); see the bone map in "
                         "core/body/retarget.py")
    used = [s for s, _ in pairs]
    mapping = {j: k for k, (_, j) in enumerate(pairs)}
    source_rest = _world(source_rig, armature.rest_matrices(source_rig, used))
    start, end = (int(round(f)) for f in source_rig.animation_data.action.frame_range)
    scene = bpy.context.scene
    world = []
    for frame in range(start, end + 1):
        scene.frame_set(frame)
        world.append([np.array(source_rig.matrix_world @ source_rig.pose.bones[n].matrix)
                      for n in used])
    heads, dirs = _heads_and_dirs(target_rig, bone_names)

    def src_head(name):
        return source_rest[used.index(source_names[name]), :3, 3]

    def tgt_head(name):
        return heads[bone_names.index(name)]

    # Up from the hips to the neck (a root's own bone may have no length), left from the
    # right hip to the left one.
    root_frames = (frame_from(src_head("Neck") - src_head("Hips"),
                              src_head("LeftUpLeg") - src_head("RightUpLeg")),
                   frame_from(tgt_head("neck01") - tgt_head("root"),
                              tgt_head("upperleg01.L") - tgt_head("upperleg01.R")))
    scale = (np.linalg.norm(tgt_head("foot.L") - tgt_head("upperleg01.L"))
             / max(np.linalg.norm(src_head("LeftFoot") - src_head("LeftUpLeg")), 1e-6))
    return retarget(np.array(world), source_rest, 0, heads, dirs, np.asarray(parents),
                    mapping, root_frames, scale)


def import_bvh(path: str):
    """Import a BVH with Blender's importer; returns its (animated) armature object."""
    before = set(bpy.data.objects)
    bpy.ops.import_anim.bvh(filepath=path, global_scale=1.0, rotate_mode='NATIVE',
                            axis_forward='-Z', axis_up='Y', update_scene_fps=False,
                            update_scene_duration=False)
    (rig,) = [o for o in bpy.data.objects if o not in before and o.type == 'ARMATURE']
    return rig


def apply_transforms(parts: dict, bone_names: list[str], parents, transforms: np.ndarray,
                     name: str) -> None:
    """Replace the reconstruction's action; per-frame detail caches belong to the old
    motion's frames, so they are removed (the rest-pose templates are kept)."""
    rig = parts["armature"]
    old = rig.animation_data.action if rig.animation_data else None
    armature.animate_armature(rig, bone_names, parents, transforms, name=name)
    if old is not None and old.users == 0:
        bpy.data.actions.remove(old)
    for obj in [parts["body"], *parts["garments"]]:
        for modifier in [m for m in obj.modifiers if m.type == 'MESH_CACHE']:
            obj.modifiers.remove(modifier)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 0, len(transforms) - 1


def apply_motion(parts: dict, result, source: str, body_model_path: str | None = None) -> int:
    """Drive the reconstruction (`parts` of `result`) with `source`: a .bvh file, a
    motion.npz, or a result folder (an SMPL-family motion needs `body_model_path`, the
    model file). Returns the number of frames."""
    from ..core.body.registry import posed_motion

    path = os.path.abspath(source)
    if path.lower().endswith(".bvh"):
        source_rig = import_bvh(path)
        try:
            transforms = bvh_transforms(source_rig, parts["armature"], result.bone_names,
                                        result.parents)
        finally:
            bpy.data.objects.remove(source_rig)
    else:
        motion = os.path.join(path, "motion.npz") if os.path.isdir(path) else path
        transforms, body_model, _ = posed_motion(motion, shape=result.shape,
                                                 body_model_path=body_model_path)
        if body_model != result.body_model:
            raise ValueError(f"{motion} is a {body_model} motion; this reconstruction uses "
                             f"{result.body_model} (use a BVH to cross skeletons)")
    apply_transforms(parts, result.bone_names, result.parents, transforms,
                     name=os.path.splitext(os.path.basename(os.path.normpath(path)))[0])
    return len(transforms)
