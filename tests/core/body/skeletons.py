"""Small body skeletons for the rig tests: SMPL's and SMPL-X's bone lists and hierarchy
with joints placed by hand (Z up, metres, the person's left on +X), and anny's skeleton
from the body model itself."""

import numpy as np

from d3human_addon.core.body.smpl_backend import SMPL_BONES, SMPLX_BONES

# SMPL's kinematic tree (each bone's parent, by name).
SMPL_PARENTS = {
    "left_hip": "pelvis", "right_hip": "pelvis", "spine1": "pelvis", "left_knee": "left_hip",
    "right_knee": "right_hip", "spine2": "spine1", "left_ankle": "left_knee",
    "right_ankle": "right_knee", "spine3": "spine2", "left_foot": "left_ankle",
    "right_foot": "right_ankle", "neck": "spine3", "left_collar": "spine3",
    "right_collar": "spine3", "head": "neck", "left_shoulder": "left_collar",
    "right_shoulder": "right_collar", "left_elbow": "left_shoulder",
    "right_elbow": "right_shoulder", "left_wrist": "left_elbow", "right_wrist": "right_elbow",
    "left_hand": "left_wrist", "right_hand": "right_wrist"}
# Left-side and midline joints of an A-posed body standing on z = 0.
JOINTS = {
    "pelvis": (0, 0, 0.95), "left_hip": (0.09, 0, 0.88), "spine1": (0, 0.01, 1.05),
    "left_knee": (0.11, -0.02, 0.5), "spine2": (0, 0.01, 1.18), "left_ankle": (0.12, 0.02, 0.08),
    "spine3": (0, 0.0, 1.25), "left_foot": (0.13, -0.1, 0.02), "neck": (0, 0.01, 1.48),
    "left_collar": (0.07, 0, 1.4), "head": (0, -0.02, 1.56), "left_shoulder": (0.18, 0, 1.42),
    "left_elbow": (0.4, 0.02, 1.22), "left_wrist": (0.6, -0.02, 1.05),
    "left_hand": (0.68, -0.03, 1.0), "jaw": (0, -0.06, 1.6), "left_eye_smplhf": (0.03, -0.09, 1.66)}
FINGER_BASE = {"thumb": (0.62, -0.07, 1.02), "index": (0.68, -0.05, 0.99),
               "middle": (0.69, -0.03, 0.98), "ring": (0.685, -0.01, 0.975),
               "pinky": (0.675, 0.01, 0.97)}


def _mirrored(name: str) -> str:
    return name.replace("right", "left") if name.startswith("right") else name


def _joint(name: str) -> np.ndarray:
    left = _mirrored(name)
    if left in JOINTS:
        point = np.array(JOINTS[left], dtype=np.float64)
    else:  # a finger: left_<finger><k>
        finger, k = left[len("left_"):-1], int(left[-1])
        base = np.array(FINGER_BASE[finger])
        point = base + (k - 1) * np.array([0.01 if finger == "thumb" else 0.005, -0.015, -0.02])
    if name.startswith("right"):
        point[0] = -point[0]
    return point


def smpl_skeleton(kind: str = "smpl"):
    """(bone names, parents (J,), rest joints (J, 3)) of SMPL ("smpl", 24 bones) or SMPL-X
    ("smplx", 55: jaw, eyes and fingers, no SMPL hand bones)."""
    names = list(SMPL_BONES if kind == "smpl" else SMPLX_BONES)
    parent_of = dict(SMPL_PARENTS, jaw="head", left_eye_smplhf="head", right_eye_smplhf="head")
    for side in ("left", "right"):
        for finger in ("thumb", "index", "middle", "ring", "pinky"):
            for k in (1, 2, 3):
                parent_of[f"{side}_{finger}{k}"] = (f"{side}_wrist" if k == 1
                                                    else f"{side}_{finger}{k - 1}")
    parents = np.array([-1] + [names.index(parent_of[n]) for n in names[1:]])
    joints = np.array([_joint(n) for n in names])
    return names, parents, joints


def anny_skeleton(anny_body):
    """anny's default person: (names, parents, rest joints)."""
    import torch

    with torch.no_grad():
        _, joints = anny_body.canonical(anny_body.default_shape())
    return list(anny_body.bone_names), anny_body.parents.numpy(), joints.double().numpy()
