"""An armature from a skeleton (names, parents, rest joints) and its motion as an action.

Bones are not connected, so every head sits exactly on its rest joint. The pose of bone j
at a frame comes from the body model's canonical->posed transform T_j (the same matrices
LBS uses): Blender poses a bone as M_pose = M_parent_pose (M_parent_rest^-1 M_rest) B,
and we need M_pose = T_j M_rest, hence B_j = M_rest^-1 T_parent^-1 T_j M_rest (T_parent = I
for the root). Blender's armature deformation with these bones is then exactly our LBS.

An armature made by `scene.rig` may differ from the body model in two recorded ways (custom
properties, read back by the functions here): its rest pose is the canonical one moved by
REST_SHIFT (standing on the floor), and its bones may be renamed (BONE_NAMES, one per body
bone). `animate_armature` and `rest_matrices` take the body model's names and canonical
transforms either way: the shift is composed into the motion (T_j shift^-1), so posed
vertices stay where the body model puts them.
"""

from __future__ import annotations

import bpy
import numpy as np

MIN_BONE_LENGTH = 0.01  # metres; Blender deletes zero-length bones
BONE_NAMES = "d3human_bones"  # the armature's name of each body-model bone, in order
REST_SHIFT = "d3human_rest_shift"  # (3,) metres: armature rest = canonical + this


def deform_names(armature_obj, bone_names: list[str]) -> list[str]:
    """The armature's names of the body model's `bone_names` (themselves unless the
    armature records others, BONE_NAMES)."""
    names = armature_obj.get(BONE_NAMES)
    return list(bone_names) if names is None else [str(n) for n in names]


def rest_shift(armature_obj) -> np.ndarray:
    """(3,) float64: how far the armature's rest pose is from canonical space (REST_SHIFT,
    zero when unrecorded)."""
    return np.array(armature_obj.get(REST_SHIFT, (0.0, 0.0, 0.0)), dtype=np.float64)


def _bone_tails(parents: np.ndarray, heads: np.ndarray) -> np.ndarray:
    """Tails toward the children's mean head, or along the parent direction for leaves."""
    count = len(parents)
    tails = np.empty_like(heads)
    children = [[] for _ in range(count)]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    for j in range(count):
        direction = np.zeros(3)
        if children[j]:
            direction = heads[children[j]].mean(axis=0) - heads[j]
        if np.linalg.norm(direction) < MIN_BONE_LENGTH and parents[j] >= 0:
            along = heads[j] - heads[parents[j]]
            norm = np.linalg.norm(along)
            direction = along / norm * max(0.5 * norm, MIN_BONE_LENGTH) if norm > 1e-9 \
                else direction
        if np.linalg.norm(direction) < MIN_BONE_LENGTH:
            direction = np.array([0.0, 0.0, 0.05])
        tails[j] = heads[j] + direction
    return tails


def build_armature(name: str, bone_names: list[str], parents: np.ndarray,
                   rest_joints: np.ndarray, collection: bpy.types.Collection):
    """Armature object whose bone heads are `rest_joints` (J,3), metres."""
    parents = np.asarray(parents, dtype=np.int64)
    heads = np.asarray(rest_joints, dtype=np.float64)
    tails = _bone_tails(parents, heads)
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    collection.objects.link(obj)
    view_layer = bpy.context.view_layer
    previous = view_layer.objects.active
    view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    edit_bones = [data.edit_bones.new(bone) for bone in bone_names]
    for j, bone in enumerate(edit_bones):
        bone.head, bone.tail = heads[j], tails[j]
        along = (tails[j] - heads[j]) / np.linalg.norm(tails[j] - heads[j])
        # Roll so that the bone's Z axis faces the body's front (-Y) where possible.
        bone.align_roll((0.0, 0.0, 1.0) if abs(along[1]) > 0.9 else (0.0, -1.0, 0.0))
        bone.use_connect = False
        if parents[j] >= 0:
            bone.parent = edit_bones[parents[j]]
    bpy.ops.object.mode_set(mode='OBJECT')
    view_layer.objects.active = previous
    for pose_bone in obj.pose.bones:
        pose_bone.rotation_mode = 'QUATERNION'
    return obj


def _armature_rest(armature_obj, names: list[str]) -> np.ndarray:
    bones = armature_obj.data.bones
    return np.array([np.array(bones[name].matrix_local) for name in names])


def rest_matrices(armature_obj, bone_names: list[str]) -> np.ndarray:
    """(J, 4, 4) float64 rest matrices of the body model's `bone_names` in canonical space
    (armature space less REST_SHIFT; for any other armature, its own bones in armature
    space)."""
    rest = _armature_rest(armature_obj, deform_names(armature_obj, bone_names))
    rest[:, :3, 3] -= rest_shift(armature_obj)
    return rest


def _matrix_to_quaternion(rot: np.ndarray) -> np.ndarray:
    """(N,3,3) rotation matrices -> (N,4) quaternions (w, x, y, z), w >= 0."""
    m = rot
    w = np.sqrt(np.clip(1.0 + m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2], 0, None)) / 2
    x = np.sqrt(np.clip(1.0 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2], 0, None)) / 2
    y = np.sqrt(np.clip(1.0 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2], 0, None)) / 2
    z = np.sqrt(np.clip(1.0 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2], 0, None)) / 2
    x = np.copysign(x, m[:, 2, 1] - m[:, 1, 2])
    y = np.copysign(y, m[:, 0, 2] - m[:, 2, 0])
    z = np.copysign(z, m[:, 1, 0] - m[:, 0, 1])
    q = np.stack([w, x, y, z], axis=1)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def pose_basis(bone_transforms: np.ndarray, parents: np.ndarray,
               rest: np.ndarray) -> np.ndarray:
    """Local pose matrices B (N, J, 4, 4) from canonical->posed transforms (N, J, 4, 4)."""
    T = np.asarray(bone_transforms, dtype=np.float64)
    parent_T = np.where((np.asarray(parents) >= 0)[None, :, None, None],
                        T[:, np.maximum(parents, 0)], np.eye(4))
    relative = np.linalg.solve(parent_T, T)
    return np.linalg.solve(rest[None], relative @ rest[None])


def _add_fcurve(channelbag, data_path: str, index: int, group: str, frames: np.ndarray,
                values: np.ndarray) -> None:
    curve = channelbag.fcurves.new(data_path, index=index, group_name=group)
    curve.keyframe_points.add(len(frames))
    curve.keyframe_points.foreach_set(
        "co", np.stack([frames, values], axis=1).astype(np.float32).ravel())
    linear = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items["LINEAR"].value
    curve.keyframe_points.foreach_set("interpolation", np.full(len(frames), linear, np.int32))
    curve.update()


def animate_armature(armature_obj, bone_names: list[str], parents: np.ndarray,
                     bone_transforms: np.ndarray, first_frame: int = 0,
                     name: str = "motion"):
    """Key every bone at every frame with the layered-action API (Blender 4.4+).

    Frame k of the motion is Blender frame `first_frame + k`. `bone_names` are the body
    model's and `bone_transforms` (N, J, 4, 4) canonical -> posed, whatever the armature
    renamed or shifted (module docstring).
    """
    parents = np.asarray(parents, dtype=np.int64)
    bone_names = deform_names(armature_obj, bone_names)
    unshift = np.eye(4)
    unshift[:3, 3] = -rest_shift(armature_obj)
    basis = pose_basis(np.asarray(bone_transforms, dtype=np.float64) @ unshift, parents,
                       _armature_rest(armature_obj, bone_names))
    count, joints = basis.shape[:2]
    frames = np.arange(first_frame, first_frame + count, dtype=np.float64)
    flat = basis.reshape(-1, 4, 4)
    scale = np.linalg.norm(flat[:, :3, :3], axis=1)  # column norms
    quats = _matrix_to_quaternion(flat[:, :3, :3] / scale[:, None, :])
    # Keep successive quaternions on the same hemisphere so interpolation takes the short way.
    quats = quats.reshape(count, joints, 4)
    flips = np.sign(np.sum(quats[1:] * quats[:-1], axis=2, keepdims=True))
    quats[1:] *= np.cumprod(np.where(flips == 0, 1, flips), axis=0)
    locations = basis[:, :, :3, 3]
    scale = scale.reshape(count, joints, 3)
    keyed_scale = np.abs(scale - 1).max() > 1e-5

    action = bpy.data.actions.new(name)
    slot = action.slots.new(id_type='OBJECT', name=armature_obj.name)
    strip = action.layers.new("motion").strips.new(type='KEYFRAME')
    channelbag = strip.channelbag(slot, ensure=True)
    for j, bone in enumerate(bone_names):
        path = f'pose.bones["{bone}"]'
        for axis in range(3):
            _add_fcurve(channelbag, path + ".location", axis, bone, frames,
                        locations[:, j, axis])
        for axis in range(4):
            _add_fcurve(channelbag, path + ".rotation_quaternion", axis, bone, frames,
                        quats[:, j, axis])
        if keyed_scale:
            for axis in range(3):
                _add_fcurve(channelbag, path + ".scale", axis, bone, frames,
                            scale[:, j, axis])
    armature_obj.animation_data_create()
    armature_obj.animation_data.action = action
    armature_obj.animation_data.action_slot = slot
    return action


def assign_bone_collections(armature_obj, groups: dict[str, str],
                            hidden: tuple[str, ...] = ()) -> None:
    """Put each bone named in `groups` (bone -> collection name) into that bone collection,
    made in the order the names first appear; those named in `hidden` start hidden."""
    data = armature_obj.data
    for bone, group in groups.items():
        collection = data.collections.get(group) or data.collections.new(group)
        collection.assign(data.bones[bone])
    for collection in data.collections:
        collection.is_visible = collection.name not in hidden


def bind_to_armature(mesh_obj, armature_obj) -> None:
    """Parent the mesh to the armature and deform it with an Armature modifier (last)."""
    mesh_obj.parent = armature_obj
    modifier = mesh_obj.modifiers.new("Armature", 'ARMATURE')
    modifier.object = armature_obj
    modifier.use_vertex_groups = True
