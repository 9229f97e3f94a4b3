"""Apply another motion to a built reconstruction: a motion.npz (same body model), the
motion of another result folder, or a BVH file through Blender's own BVH importer and a
bone map (`core.body.retarget`; the CMU / Mixamo one by default).

A retargeted BVH starts where the reconstruction stood at its frame 0: the root above the
same spot and the lowest body vertex as high as it was then (the floor), whichever way the
BVH stores the hip height (its root OFFSET or its position channels).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import bpy
import numpy as np

from . import armature, objects


@dataclass
class AppliedMotion:
    """What `apply_motion` did: the frames keyed, the objects whose per-frame detail cache
    was removed, and the bone map's joints the BVH does not have (they drive nothing)."""

    frames: int
    detail_removed: list[str] = field(default_factory=list)
    missing_joints: list[str] = field(default_factory=list)


def bvh_transforms(source_rig, target_rig, bone_names: list[str], parents: np.ndarray,
                   drives: dict[str, str], match_rest: bool = False) -> np.ndarray:
    """Canonical -> posed transforms (N, J, 4, 4), armature space, of `target_rig`'s bones
    following the animated `source_rig` (e.g. an imported BVH) over its action's frame
    range. `drives`: body bone -> source bone, as `core.body.retarget.resolve_bone_map`
    returns it. The root starts at its rest position."""
    from ..core.body.retarget import (LEFT_FOOT, LEFT_HIP, NECK, RIGHT_HIP, ROOT, frame_from,
                                      retarget)

    used = list(dict.fromkeys(drives.values()))  # a joint may drive several bones
    mapping = {bone_names.index(bone): used.index(joint) for bone, joint in drives.items()}
    source_rest = np.array(source_rig.matrix_world) @ armature.rest_matrices(source_rig, used)
    start, end = (int(round(f)) for f in source_rig.animation_data.action.frame_range)
    scene = bpy.context.scene
    current = scene.frame_current
    world = []
    for frame in range(start, end + 1):
        scene.frame_set(frame)
        world.append([np.array(source_rig.matrix_world @ source_rig.pose.bones[n].matrix)
                      for n in used])
    scene.frame_set(current)
    rest = armature.rest_matrices(target_rig, bone_names)
    heads, dirs = rest[:, :3, 3], rest[:, :3, 1]

    def src(bone):
        return source_rest[used.index(drives[bone]), :3, 3]

    def tgt(bone):
        return heads[bone_names.index(bone)]

    # Up from the hips to the neck (a root's own bone may have no length), left from the
    # right hip to the left one.
    root_frames = (frame_from(src(NECK) - src(ROOT), src(LEFT_HIP) - src(RIGHT_HIP)),
                   frame_from(tgt(NECK) - tgt(ROOT), tgt(LEFT_HIP) - tgt(RIGHT_HIP)))
    scale = (np.linalg.norm(tgt(LEFT_FOOT) - tgt(LEFT_HIP))
             / max(np.linalg.norm(src(LEFT_FOOT) - src(LEFT_HIP)), 1e-6))
    return retarget(np.array(world), source_rest, used.index(drives[ROOT]), heads, dirs,
                    np.asarray(parents), mapping, root_frames, scale, match_rest=match_rest)


def import_bvh(path: str):
    """Import a BVH with Blender's importer; returns its (animated) armature object."""
    before = set(bpy.data.objects)
    bpy.ops.import_anim.bvh(filepath=path, global_scale=1.0, rotate_mode='NATIVE',
                            axis_forward='-Z', axis_up='Y', update_scene_fps=False,
                            update_scene_duration=False)
    (rig,) = [o for o in bpy.data.objects if o not in before and o.type == 'ARMATURE']
    return rig


def remove_imported(rig, actions) -> None:
    """Remove an imported rig and what the importer made for it (its armature data and
    `actions`) once nothing else uses them, so no orphan data stays in the file."""
    data = rig.data
    bpy.data.objects.remove(rig)
    for action in actions:
        if action.users == 0:
            bpy.data.actions.remove(action)
    if data.users == 0:
        bpy.data.armatures.remove(data)


def apply_transforms(parts: dict, bone_names: list[str], parents, transforms: np.ndarray,
                     name: str) -> list[str]:
    """Replace the reconstruction's action. Per-frame detail (Mesh Cache or shape keys)
    belongs to the old motion's frames, so it is removed (the rest-pose templates are
    kept); returns the names of the objects that had some."""
    rig = parts["armature"]
    old = rig.animation_data.action if rig.animation_data else None
    armature.animate_armature(rig, bone_names, parents, transforms, name=name)
    if old is not None and old.users == 0:
        bpy.data.actions.remove(old)
    removed = [obj.name for obj in [parts["body"], *parts["garments"]]
               if objects.remove_detail(obj)]
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 0, len(transforms) - 1
    return removed


def retargeted_bvh(parts: dict, result, path: str, bone_map=None,
                   match_rest: bool = False) -> tuple[np.ndarray, list[str]]:
    """(transforms (N, J, 4, 4), the map's joints the BVH lacks) of the BVH at `path` on
    the reconstruction `parts` of `result`, standing where its frame 0 stood. `bone_map`:
    BVH joint -> body bone, a dict or pairs (default `ANNY_BONE_MAP`); InputError naming
    the file when it does not fit the BVH or the body."""
    from ..core.body.retarget import (ANNY_BONE_MAP, bvh_joint_names, resolve_bone_map,
                                      stand_like)
    from ..core.errors import InputError

    drives, missing = resolve_bone_map(ANNY_BONE_MAP if bone_map is None else bone_map,
                                       bvh_joint_names(path), result.bone_names, path)
    actions = set(bpy.data.actions)
    source_rig = import_bvh(path)
    try:
        absent = [joint for joint in drives.values() if joint not in source_rig.data.bones]
        if absent:
            raise InputError(f"{path}: Blender's BVH importer made no bone for joint "
                             f"{absent[0]!r}")
        transforms = bvh_transforms(source_rig, parts["armature"], result.bone_names,
                                    result.parents, drives, match_rest=match_rest)
    finally:
        remove_imported(source_rig, [a for a in bpy.data.actions if a not in actions])
    detail = result.body_detail
    transforms = stand_like(transforms, result.bone_transforms[0], result.body_verts,
                            result.body_weights, result.rest_joints[0],
                            None if detail is None else result.body_verts + detail[0])
    return transforms, missing


def apply_motion(parts: dict, result, source: str, body_model_path: str | None = None,
                 bone_map=None, match_rest: bool = False) -> AppliedMotion:
    """Drive the reconstruction (`parts` of `result`) with `source`: a .bvh file (through
    `bone_map`, default `core.body.retarget.ANNY_BONE_MAP`; `match_rest`: see
    `core.body.retarget`), a motion.npz, or a result folder (an SMPL-family motion needs
    `body_model_path`, the model file)."""
    from ..core.body.registry import posed_motion

    path = os.path.abspath(source)
    missing = []
    if path.lower().endswith(".bvh"):
        transforms, missing = retargeted_bvh(parts, result, path, bone_map, match_rest)
    else:
        motion = os.path.join(path, "motion.npz") if os.path.isdir(path) else path
        transforms, body_model, _ = posed_motion(motion, shape=result.shape,
                                                 body_model_path=body_model_path)
        if body_model != result.body_model:
            raise ValueError(f"{motion} is a {body_model} motion; this reconstruction uses "
                             f"{result.body_model} (use a BVH to cross skeletons)")
    removed = apply_transforms(parts, result.bone_names, result.parents, transforms,
                               name=os.path.splitext(os.path.basename(os.path.normpath(path)))[0])
    return AppliedMotion(len(transforms), removed, missing)
