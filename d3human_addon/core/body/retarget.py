"""Drive our skeleton with the motion of another one (a BVH, another rig).

Rest to rest: every mapped target bone turns in the world by the rotation its source bone
made away from ITS OWN rest pose, after one rotation G that turns our rest facing into the
source's:

    R_j(t) = D_s(t) G,   D_s(t) = S_s(t) S_s(rest)^-1

so a source frame equal to its rest pose gives our rest pose (turned by G), whatever the two
rest poses are (a T-posed BVH against the A-posed body, a thigh tilted otherwise).
`match_rest` first turns each of our bones onto its source bone's rest direction instead
(G becomes A_j: our rest -> source rest, bone by bone), for a source whose motion only makes
sense from its own rest pose: a T-posed BVH then lifts the body's arms at its rest frame.

Unmapped target bones turn with their parent. Heads stay attached to their parents, so
the output is the canonical -> posed transform of every bone, ready for LBS or an action.
The root follows the source root's displacement since the first frame, scaled by the ratio
of leg lengths; `stand_like` then puts the motion where the body stood, on its floor.

Which BVH joint drives which body bone is a bone map (`ANNY_BONE_MAP` by default):
`resolve_bone_map` checks one against a BVH and the body, `guess_bone_map` proposes one
for a BVH's joints (`bvh_joint_names`).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..naming import unique_name

# BVH joint names (CMU / Mixamo style; a "mixamorig:" prefix is ignored) -> anny bones.
ANNY_BONE_MAP = {
    "Hips": "root", "Spine": "spine05", "Spine1": "spine03", "Spine2": "spine01",
    "Neck": "neck01", "Head": "head",
    "LeftShoulder": "clavicle.L", "LeftArm": "upperarm01.L", "LeftForeArm": "lowerarm01.L",
    "LeftHand": "wrist.L", "RightShoulder": "clavicle.R", "RightArm": "upperarm01.R",
    "RightForeArm": "lowerarm01.R", "RightHand": "wrist.R",
    "LeftUpLeg": "upperleg01.L", "LeftLeg": "lowerleg01.L", "LeftFoot": "foot.L",
    "RightUpLeg": "upperleg01.R", "RightLeg": "lowerleg01.R", "RightFoot": "foot.R",
}
# Body bones every map must drive: the root, and what aligns and sizes the two skeletons
# (up: root -> neck, left: right hip -> left hip, leg length: left hip -> left foot).
ROOT, NECK, LEFT_HIP, RIGHT_HIP, LEFT_FOOT = ("root", "neck01", "upperleg01.L",
                                              "upperleg01.R", "foot.L")
ANCHORS = (ROOT, NECK, LEFT_HIP, RIGHT_HIP, LEFT_FOOT)

# Other skeletons' names of the CMU / Mixamo joints, best first (lower case, letters and
# digits only, the side taken off): SMPL, Daz/Poser, 3ds Max Biped, Rigify-like rigs.
_ALIASES = {
    "Hips": ("hips", "hip", "pelvis"),
    "Spine": ("spine", "abdomen", "abdomenlower", "lowerspine"),
    "Spine1": ("spine1", "abdomenupper", "chestlower"),
    "Spine2": ("spine2", "chest", "spine3", "chestupper", "upperchest"),
    "Neck": ("neck", "neck1"),
    "Head": ("head",),
    # SMPL's "shoulder" is the upper arm, beside its "collar": collars win the clavicle.
    "Shoulder": ("collar", "clavicle", "clav", "shoulder"),
    "Arm": ("arm", "upperarm", "uparm", "shldr", "shoulder", "humerus"),
    "ForeArm": ("forearm", "lowerarm", "elbow", "lowarm"),
    "Hand": ("wrist", "hand"),  # SMPL's "hand" is the base of the fingers
    "UpLeg": ("upleg", "upperleg", "thigh", "femur", "hip"),
    "Leg": ("leg", "lowerleg", "shin", "calf", "knee"),
    "Foot": ("ankle", "foot"),  # SMPL's "foot" is the toes
}
_SIDED = ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot")
_SIDE_PATTERNS = tuple(re.compile(p, flags) for p, flags in (  # group 1: the side
    (r"^(left|right)", re.I), (r"[_.\-\s]?(left|right)$", re.I),
    (r"^([lr])[_.\-\s]", re.I), (r"[_.\-\s]([lr])$", re.I),
    (r"^([lr])(?=[A-Z])", 0),          # Daz "lThigh"
    (r"^([LR])(?=[A-Z][a-z])", 0)))    # CMU "LHipJoint"
_RIG_PREFIX = re.compile(r"^bip\d*[_\s]", re.I)      # 3ds Max Biped "Bip01 L Thigh"
MAX_BVH_BYTES = 1 << 32
HIERARCHY_BYTES = 4 << 20  # the joints come before the motion: no need to read it all


def normalized_bvh_name(name: str) -> str:
    return name.split(":")[-1]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True).clip(1e-12)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) smallest rotation taking direction a to direction b."""
    a, b = _unit(a), _unit(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        perpendicular = _unit(np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0]))
        return 2 * np.outer(perpendicular, perpendicular) - np.eye(3)
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def frame_from(up: np.ndarray, left: np.ndarray) -> np.ndarray:
    """(3, 3) orthonormal frame (columns left, forward, up) from two rough directions."""
    up = _unit(up)
    left = _unit(left - np.dot(left, up) * up)
    return np.stack([left, np.cross(up, left), up], axis=1)


def _rest_alignment(source_rest, target_dirs, parents, mapping, facing, match_rest):
    """(J, 3, 3) A_j: the world rotation that carries bone j from our rest pose to the one
    it starts the motion from: the facing G for every bone, or with `match_rest` each bone
    first along with its parent (facing, twist), then the smallest extra turn onto its
    source bone."""
    A = np.repeat(facing[None], len(parents), axis=0)
    if not match_rest:
        return A
    for j, p in enumerate(parents):
        s = mapping.get(j)
        if p >= 0:
            A[j] = A[p] if s is None else \
                rotation_between(A[p] @ target_dirs[j], source_rest[s, :3, 1]) @ A[p]
    return A


def retarget(source_world: np.ndarray, source_rest: np.ndarray, source_root: int,
             target_heads: np.ndarray, target_dirs: np.ndarray, parents: np.ndarray,
             mapping: dict[int, int], root_frames: tuple[np.ndarray, np.ndarray],
             scale: float, match_rest: bool = False) -> np.ndarray:
    """Canonical -> posed transforms of the target skeleton.

    Args:
        source_world: (N, S, 4, 4) source bones' world matrices per frame.
        source_rest: (S, 4, 4) the same at rest; bone direction is each matrix's Y axis.
        source_root: index of the source root (its head displacement moves ours).
        target_heads: (J, 3) rest heads; target_dirs (J, 3) rest bone directions (read
            only with `match_rest`).
        parents: (J,) target parents, parents before children, -1 for the root.
        mapping: target bone index -> source bone index; must contain the root (0).
        root_frames: (source rest frame, target rest frame), (3, 3) each, from
            `frame_from`: aligns facing as well as up for the root.
        scale: target / source size, applied to the root displacement.
        match_rest: turn our bones onto the source's rest pose first (module doc).
    Returns:
        (N, J, 4, 4) float64; at the first frame the root head is at its rest position.
    """
    frames, joints = len(source_world), len(parents)
    R = np.zeros((frames, joints, 3, 3))
    T = np.tile(np.eye(4), (frames, joints, 1, 1))
    A = _rest_alignment(source_rest, target_dirs, parents, mapping,
                        root_frames[0] @ root_frames[1].T, match_rest)
    for j in range(joints):
        s, p = mapping.get(j), parents[j]
        if s is None:
            R[:, j] = R[:, p] @ A[p].T @ A[j] if p >= 0 else A[j]
        else:
            delta = source_world[:, s, :3, :3] @ np.linalg.inv(source_rest[s, :3, :3])
            R[:, j] = delta @ A[j]
    # Displacement since the first frame: a BVH root's rest OFFSET may be the hip height
    # (Mixamo) or zero with the height in its position channels (CMU).
    shift = source_world[:, source_root, :3, 3] - source_world[:1, source_root, :3, 3]
    for j in range(joints):
        T[:, j, :3, :3] = R[:, j]
        if parents[j] < 0:
            head = target_heads[j] + scale * shift
        else:
            parent = T[:, parents[j]]
            head = np.einsum("nrc,c->nr", parent[:, :3, :3], target_heads[j]) + parent[:, :3, 3]
        T[:, j, :3, 3] = head - np.einsum("nrc,c->nr", R[:, j], target_heads[j])
    return T


def skinned(transforms: np.ndarray, verts: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(V, 3) `verts` (V, 3, canonical) posed by one frame's (J, 4, 4) transforms with
    dense (V, J) weights: LBS in numpy, for the Blender side that may lack torch."""
    blended = (weights @ transforms[:, :3, :].reshape(len(transforms), 12)).reshape(-1, 3, 4)
    return np.einsum("vrc,vc->vr", blended[:, :, :3], verts) + blended[:, :, 3]


def stand_like(transforms: np.ndarray, reference: np.ndarray, verts: np.ndarray,
               weights: np.ndarray, root_head: np.ndarray,
               reference_verts: np.ndarray | None = None) -> np.ndarray:
    """Move a whole motion so that its first frame stands where `reference` does.

    Horizontally the root goes where the reference's root is; vertically the lowest
    skinned vertex goes as high as the reference's lowest one (the floor the body stood on;
    world Z is up). Every later frame moves by the same offset, so the motion's own
    displacement is kept.

    Args:
        transforms: (N, J, 4, 4) canonical -> posed transforms of the new motion.
        reference: (J, 4, 4) the pose to stand like (e.g. frame 0 of the reconstruction).
        verts: (V, 3) canonical body vertices, metres; weights (V, J) dense, rows sum to 1.
        root_head: (3,) the root's canonical head (bone 0).
        reference_verts: (V, 3) the body as the reference poses it (e.g. with its per-frame
            detail); default `verts`.
    Returns:
        (N, J, 4, 4) float64.
    """
    def root_at(T):
        return T[0, :3, :3] @ root_head + T[0, :3, 3]

    lowest = skinned(transforms[0], verts, weights)[:, 2].min()
    floor = skinned(reference, verts if reference_verts is None else reference_verts,
                    weights)[:, 2].min()
    offset = root_at(reference) - root_at(transforms[0])
    offset[2] = floor - lowest
    out = np.array(transforms, dtype=np.float64)
    out[..., :3, 3] += offset
    return out


def _pairs(bone_map) -> list[tuple[str, str]]:
    items = bone_map.items() if isinstance(bone_map, Mapping) else bone_map
    return [(str(s), str(t or "")) for s, t in items]


def _listing(names: list[str], count: int = 12) -> str:
    return ", ".join(names[:count]) + (" ..." if len(names) > count else "")


def resolve_bone_map(bone_map: Mapping[str, str] | Iterable[tuple[str, str]],
                     joints: list[str], bones: list[str],
                     path: str) -> tuple[dict[str, str], list[str]]:
    """Which BVH joint drives which body bone.

    Args:
        bone_map: BVH joint -> body bone, a dict or (joint, bone) pairs (one joint may
            drive several bones); an empty bone: not used. A joint name matches exactly,
            else with a "prefix:" (Mixamo's "mixamorig:") dropped from both sides.
        joints: the BVH's joint names; bones: the body's bone names; path: the BVH file.
    Returns:
        (drives, missing): body bone -> BVH joint, in the body's bone order; the map's
        joints the BVH does not have (a default map names more joints than most BVHs).
    Raises:
        InputError naming `path`: a bone that is not the body's, a bone driven twice, or
        no joint for one of `ANCHORS` (the root, neck, hips, left foot).
    """
    known, stripped = set(joints), {}
    for joint in joints:
        stripped.setdefault(normalized_bvh_name(joint), joint)
    order = {bone: k for k, bone in enumerate(bones)}
    drives, wanted, missing = {}, {}, []
    for source, target in _pairs(bone_map):
        if not target:
            continue
        if target not in order:
            raise InputError(f"{path}: the bone map sends joint {source!r} to {target!r}, "
                             f"which is not a bone of the body (its bones: "
                             f"{_listing(bones)})")
        wanted.setdefault(target, source)
        joint = source if source in known else stripped.get(normalized_bvh_name(source))
        if joint is None:
            missing.append(source)
        elif target in drives:
            raise InputError(f"{path}: the bone map sends both {drives[target]!r} and "
                             f"{joint!r} to {target!r}; a bone follows one joint")
        else:
            drives[target] = joint
    for anchor in ANCHORS:
        if anchor in drives:
            continue
        if anchor in wanted:
            raise InputError(f"{path}: has no joint {wanted[anchor]!r} (the bone map's "
                             f"joint for the body's {anchor!r}); its joints: "
                             f"{_listing(joints)}")
        usual = next(s for s, t in ANNY_BONE_MAP.items() if t == anchor)
        raise InputError(f"{path}: the bone map sends no joint to the body's {anchor!r} "
                         f"(CMU and Mixamo call it {usual!r}); its joints: "
                         f"{_listing(joints)}")
    return dict(sorted(drives.items(), key=lambda item: order[item[0]])), missing


def _side_and_key(name: str) -> tuple[str, str]:
    """("Left" | "Right" | "", the rest in lower-case letters and digits) of a joint."""
    name = _RIG_PREFIX.sub("", normalized_bvh_name(name).strip())
    for pattern in _SIDE_PATTERNS:
        match = pattern.search(name)
        if match and len(name) > len(match.group(0)):
            side = "Left" if match.group(1)[0] in "lL" else "Right"
            rest = name[:match.start()] + name[match.end():]
            return side, re.sub(r"[^a-z0-9]", "", rest.lower())
    return "", re.sub(r"[^a-z0-9]", "", name.lower())


def guess_bone_map(joints: list[str]) -> dict[str, str]:
    """A bone map for these BVH joints: CMU / Mixamo names first (with or without a
    "prefix:"), then other skeletons' names (SMPL, Daz, Biped, "L_", ".L", "Left" sides),
    then the BVH's root as the hips. Joints left out drive nothing; each body bone is
    guessed at most once. Returns joint -> body bone, in the joints' order."""
    guess = {}
    for joint in joints:
        target = ANNY_BONE_MAP.get(normalized_bvh_name(joint))
        if target and target not in guess.values():
            guess[joint] = target
    keys = {joint: _side_and_key(joint) for joint in joints}
    for part, aliases in _ALIASES.items():
        for side in ("Left", "Right") if part in _SIDED else ("",):
            target = ANNY_BONE_MAP[side + part]
            if target in guess.values():
                continue
            match = next((joint for alias in aliases for joint in joints
                          if joint not in guess and keys[joint] == (side, alias)), None)
            if match is not None:
                guess[match] = target
    if joints and ROOT not in guess.values() and joints[0] not in guess:
        guess[joints[0]] = ROOT
    return {joint: guess[joint] for joint in joints if joint in guess}


def bvh_joint_names(path: str) -> list[str]:
    """The joint names of a BVH file's HIERARCHY, as Blender's importer names its bones
    (words joined by '_', a repeated name numbered .001, ...)."""
    from ..io.layout import read_regular_file  # imported here: layout loads OpenCV

    data = read_regular_file(Path(path), "BVH file", MAX_BVH_BYTES, count=HIERARCHY_BYTES)
    lines = [line.split() for line in data.decode("utf-8", errors="replace").splitlines()]
    lines = [words for words in lines if words]
    if not lines or lines[0][0].lower() != "hierarchy":
        raise InputError(f"{path}: not a BVH file (it does not start with HIERARCHY)")
    names = []
    for words in lines:
        keyword = words[0].lower()
        if keyword == "motion":
            break
        if keyword in ("root", "joint") and len(words) > 1:
            names.append(unique_name("_".join(words[1:]), names))
    if not names:
        raise InputError(f"{path}: its HIERARCHY has no ROOT joint")
    return names
