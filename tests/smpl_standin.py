"""A stand-in SMPL model file and a small synthetic SMPL sequence made with it (tests only).

SMPL's own files cannot ship with the project, so the SMPL-family tests build a file in the
same layout (`core/body/smpl_backend.py` reads it): SMPL's 24 joints in SMPL's order, at
positions close to the neutral SMPL template's (metres, Y up, facing +Z, T-pose), and a closed
human-sized body made of rounded parts around the bones, smoothly unioned and extracted as one
watertight surface. Skinning weights come from the nearest bones, the joint regressor
reproduces the joints exactly, the shape directions are smooth (scale, girth, low-frequency
bumps) and the pose correctives are zero.

    model = write_standin_model(tmp / "SMPL_NEUTRAL.npz")
    seq = make_smpl_sequence(tmp / "seq", model)

The sequence's masks are rendered with the project's rasterizer from the posed stand-in body
plus a "garment": the torso, upper-arm and thigh part of the body, inflated by a centimetre
(label 2 where it is in front, label 1 for the rest of the visible body).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from d3human_addon.core.body.smpl_backend import SMPL_BONES

# Parent of each SMPL joint (SMPL's kintree_table row 0; -1 for the root).
SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]
# Rest joints, SMPL's native frame (Y up, +Z forward, +X the person's left), metres; close to
# the neutral SMPL template's, made left/right symmetric.
SMPL_JOINTS = np.array([
    [0.000, -0.223, 0.028],   # pelvis
    [0.070, -0.314, 0.022],   # left_hip
    [-0.070, -0.314, 0.022],  # right_hip
    [0.000, -0.103, 0.012],   # spine1
    [0.105, -0.674, 0.016],   # left_knee
    [-0.105, -0.674, 0.016],  # right_knee
    [0.000, 0.027, 0.004],    # spine2
    [0.090, -1.078, -0.027],  # left_ankle
    [-0.090, -1.078, -0.027], # right_ankle
    [0.000, 0.081, 0.029],    # spine3
    [0.119, -1.138, 0.087],   # left_foot
    [-0.119, -1.138, 0.087],  # right_foot
    [0.000, 0.293, -0.016],   # neck
    [0.075, 0.202, -0.005],   # left_collar
    [-0.075, 0.202, -0.005],  # right_collar
    [0.000, 0.361, 0.035],    # head
    [0.172, 0.225, -0.019],   # left_shoulder
    [-0.172, 0.225, -0.019],  # right_shoulder
    [0.436, 0.207, -0.043],   # left_elbow
    [-0.436, 0.207, -0.043],  # right_elbow
    [0.689, 0.219, -0.044],   # left_wrist
    [-0.689, 0.219, -0.044],  # right_wrist
    [0.773, 0.210, -0.053],   # left_hand
    [-0.773, 0.210, -0.053],  # right_hand
])
# The bone each joint drives, as a segment from the joint: to this child, or (leaves) along
# this offset. Skinning weights follow the nearest segments.
_SEGMENT_CHILD = {0: 3, 1: 4, 2: 5, 3: 6, 4: 7, 5: 8, 6: 9, 7: 10, 8: 11, 9: 12, 12: 15,
                  13: 16, 14: 17, 16: 18, 17: 19, 18: 20, 19: 21, 20: 22, 21: 23}
_LEAF_OFFSET = {10: (0.0, -0.01, 0.08), 11: (0.0, -0.01, 0.08), 15: (0.0, 0.17, 0.0),
                22: (0.08, 0.0, 0.0), 23: (-0.08, 0.0, 0.0)}
# Joints whose part the garment covers (torso, upper arms, thighs): a jumpsuit with short legs.
GARMENT_BONES = ("pelvis", "spine1", "spine2", "spine3", "left_hip", "right_hip",
                 "left_collar", "right_collar", "left_shoulder", "right_shoulder")
GARMENT_EASE = 0.012   # metres the garment stands off the posed body
N_BETAS = 10


# ---- the body as a signed distance -----------------------------------------------------------
def _capsule(points, a, b, ra, rb):
    """Distance to a round cone from a (radius ra) to b (radius rb), minus its radius."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    t = np.clip((points - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1) - (ra + (rb - ra) * t)


def _ellipsoid(points, centre, radii):
    """First-order signed distance of an ellipsoid (exact on its surface, smooth elsewhere)."""
    q = (points - np.asarray(centre, float)) / np.asarray(radii, float)
    k = np.linalg.norm(q, axis=1)
    return (k - 1.0) * k / np.maximum(np.linalg.norm(q / np.asarray(radii, float), axis=1), 1e-9)


def _smooth_union(a, b, k=0.025):
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def body_sdf(points: np.ndarray) -> np.ndarray:
    """(P, 3) native-frame points, metres -> (P,) signed distance of the stand-in body (< 0 in)."""
    J = SMPL_JOINTS
    parts = [
        _ellipsoid(points, (0.0, -0.26, 0.01), (0.155, 0.12, 0.11)),     # hips
        _ellipsoid(points, (0.0, -0.06, 0.01), (0.135, 0.17, 0.095)),    # belly
        _ellipsoid(points, (0.0, 0.14, 0.0), (0.165, 0.13, 0.11)),       # chest
        _capsule(points, (0.0, 0.24, -0.01), J[15], 0.055, 0.05),        # neck
        _ellipsoid(points, (0.0, 0.46, 0.025), (0.08, 0.11, 0.095)),     # head
    ]
    for side in (1, 2):  # left, right (SMPL index of the hip; arms/legs follow)
        hip, knee, ankle, foot = J[side], J[side + 3], J[side + 6], J[side + 9]
        collar, shoulder, elbow, wrist, hand = (J[side + 12], J[side + 15], J[side + 17],
                                                J[side + 19], J[side + 21])
        sign = 1.0 if side == 1 else -1.0
        heel = ankle + (0.0, -0.05, -0.04)
        parts += [
            _capsule(points, hip, knee, 0.075, 0.05),
            _capsule(points, knee, ankle, 0.05, 0.035),
            _capsule(points, heel, foot + (0.0, -0.01, 0.06), 0.033, 0.028),
            _capsule(points, collar, shoulder, 0.055, 0.05),
            _capsule(points, shoulder, elbow, 0.05, 0.04),
            _capsule(points, elbow, wrist, 0.04, 0.03),
            _capsule(points, wrist, hand + (sign * 0.07, 0.0, 0.0), 0.03, 0.025),
        ]
    out = parts[0]
    for part in parts[1:]:
        out = _smooth_union(out, part)
    return out


def _surface(cell: float) -> tuple[np.ndarray, np.ndarray]:
    """The zero level of `body_sdf` on a Kuhn grid of `cell` metres: (V, 3), (F, 3)."""
    import torch

    from d3human_addon.core.geometry.marching_tets import marching_tets
    from d3human_addon.core.geometry.mesh import remove_unused_vertices
    from d3human_addon.core.geometry.tetgrid import build_band_grid

    lo = SMPL_JOINTS.min(0) - 0.3
    hi = SMPL_JOINTS.max(0) + 0.3
    grid = build_band_grid(body_sdf, lo, hi, cell, 1.5 * cell, use_cache=False)
    # Grid values near zero would put surface vertices (almost) on grid vertices: slivers and
    # zero-area faces. Moving them a tenth of a cell off the surface keeps every face sound.
    sdf = grid.sdf.clone()
    near = sdf.abs() < 0.1 * cell
    sdf[near] = torch.where(sdf[near] < 0, -0.1 * cell, 0.1 * cell)
    verts, faces, _ = marching_tets(grid.verts, sdf, grid)
    verts, faces, _ = remove_unused_vertices(verts.numpy(), faces.numpy())
    return np.asarray(verts, np.float64), np.asarray(faces, np.int64)


def _segments() -> tuple[np.ndarray, np.ndarray]:
    starts = SMPL_JOINTS.copy()
    ends = np.array([SMPL_JOINTS[_SEGMENT_CHILD[j]] if j in _SEGMENT_CHILD
                     else SMPL_JOINTS[j] + np.asarray(_LEAF_OFFSET[j]) for j in range(24)])
    return starts, ends


def _skinning_weights(verts: np.ndarray, falloff: float = 0.012) -> np.ndarray:
    """(V, 24) weights, from the distance to each joint's bone segment (nearest dominates)."""
    starts, ends = _segments()
    ab = ends - starts
    t = np.clip(np.einsum("vjc,jc->vj", verts[:, None] - starts, ab) / (ab * ab).sum(1), 0, 1)
    closest = starts + t[..., None] * ab
    d = np.linalg.norm(verts[:, None] - closest, axis=2)
    w = np.exp(-(d - d.min(1, keepdims=True)) / falloff)
    w[w < 1e-3] = 0.0
    return w / w.sum(1, keepdims=True)


def _joint_regressor(verts: np.ndarray) -> np.ndarray:
    """(24, V) non-negative rows summing to 1 that give back `SMPL_JOINTS` from `verts`
    (like SMPL's: each joint a convex combination of the surface vertices around it)."""
    from scipy.optimize import nnls

    regressor = np.zeros((24, len(verts)))
    order = np.argsort(np.linalg.norm(verts[None] - SMPL_JOINTS[:, None], axis=2), axis=1)
    for j, joint in enumerate(SMPL_JOINTS):
        for count in (32, 64, 128, 256):
            near = order[j, :count]
            A = np.vstack([verts[near].T, np.ones(count)])
            w, residual = nnls(A, np.append(joint, 1.0), maxiter=50 * count)
            if residual < 1e-7:
                break
        else:
            raise AssertionError(f"joint {SMPL_BONES[j]} is outside its vertices' hull")
        regressor[j, near] = w / w.sum()
    return regressor


def _shape_directions(verts: np.ndarray, faces: np.ndarray, seed: int) -> np.ndarray:
    """(V, 3, N_BETAS) smooth shape directions: height scale, girth, low-frequency bumps."""
    import trimesh

    rng = np.random.default_rng(seed)
    normals = trimesh.Trimesh(verts, faces, process=False).vertex_normals
    dirs = np.zeros((len(verts), 3, N_BETAS))
    dirs[:, :, 0] = 0.03 * (verts - SMPL_JOINTS[0])             # 3 % taller per unit
    dirs[:, :, 1] = 0.01 * normals                              # 1 cm wider per unit
    for k in range(2, N_BETAS):
        freq = rng.normal(size=3) * 3.0
        phase = rng.uniform(0, 2 * np.pi)
        dirs[:, :, k] = (0.004 * np.sin(verts @ freq + phase))[:, None] * normals
    return dirs


def standin_arrays(cell: float = 0.03, seed: int = 0) -> dict[str, np.ndarray]:
    """The stand-in model's arrays, in the official SMPL file layout and dtypes."""
    verts, faces = _surface(cell)
    kintree = np.stack([np.array([2**32 - 1] + SMPL_PARENTS[1:], dtype=np.int64),
                        np.arange(24)]).astype(np.uint32)
    return {
        "v_template": verts,
        "shapedirs": _shape_directions(verts, faces, seed),
        "posedirs": np.zeros((len(verts), 3, 9 * 23)),
        "J_regressor": _joint_regressor(verts),
        "weights": _skinning_weights(verts),
        "kintree_table": kintree,
        "f": faces.astype(np.uint32),
    }


def write_standin_model(path: str | Path, **options) -> Path:
    """Write the stand-in model as an SMPL .npz (name it SMPL_NEUTRAL.npz for folder lookup)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **standin_arrays(**options))
    return path


# ---- a sequence made with it -----------------------------------------------------------------
def standin_motion(frames: int, seed: int = 0) -> dict[str, np.ndarray]:
    """SMPL motion.npz arrays: a slow turn with the arms lowered and a little knee bend."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, frames)
    poses = np.zeros((frames, 24, 3))
    poses[:, 0, 1] = np.radians(35.0) * t                       # turn about SMPL's up axis
    for joint, sign in ((13, -1), (14, 1)):                      # collars
        poses[:, joint, 2] = sign * np.radians(12.0)
    for joint, sign in ((16, -1), (17, 1)):                      # shoulders: arms down to ~60 deg
        poses[:, joint, 2] = sign * np.radians(48.0 + 6.0 * np.sin(np.pi * t))
    for joint, sign in ((18, 1), (19, -1)):                      # elbows bend forward
        poses[:, joint, 1] = sign * np.radians(15.0)
    poses[:, 4, 0] = poses[:, 5, 0] = np.radians(8.0) * np.sin(np.pi * t)   # knees
    trans = np.stack([0.03 * t, np.zeros(frames), 0.02 * t], axis=1)
    return {"body_model": np.array("smpl"), "gender": np.array("neutral"),
            "betas": (rng.normal(size=N_BETAS) * 0.5).astype(np.float32),
            "poses": poses.reshape(frames, 72).astype(np.float32),
            "trans": trans.astype(np.float32)}


def standin_camera(points: np.ndarray, width: int, height: int, fov_deg: float = 40.0):
    """A level camera on the -Y side looking along +Y (OpenCV) that frames `points` (world).

    Returns K (3, 3) and world_to_camera (4, 4) float64.
    """
    lo, hi = points.min(0), points.max(0)
    centre = 0.5 * (lo + hi)
    focal = 0.5 * height / np.tan(np.radians(fov_deg) / 2)
    half = 0.5 * (hi - lo) * 1.15
    distance = max(half[2] * focal / (0.5 * height), half[0] * focal / (0.5 * width))
    eye = np.array([centre[0], lo[1] - distance, centre[2]])
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    world_to_camera = np.eye(4)
    world_to_camera[:3, :3] = rotation
    world_to_camera[:3, 3] = -rotation @ eye
    K = np.array([[focal, 0.0, (width - 1) / 2], [0.0, focal, (height - 1) / 2], [0, 0, 1.0]])
    return K, world_to_camera


def garment_faces(weights: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces whose three corners are driven mostly by `GARMENT_BONES`."""
    covered = np.isin(weights.argmax(1), [SMPL_BONES.index(b) for b in GARMENT_BONES])
    return faces[covered[faces].all(1)]


def _write_png(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", image)
    assert ok, path
    path.write_bytes(buf.tobytes())


def make_smpl_sequence(root: str | Path, model_path: str | Path, frames: int = 5,
                       width: int = 64, height: int = 96, seed: int = 0) -> Path:
    """Write a complete SMPL sequence folder at `root` (DESIGN.md §3) and return it.

    Images, label masks and camera come from the stand-in body posed with
    `standin_motion(frames)` (the exact motion: no estimator noise).
    """
    import torch

    from d3human_addon.core.body.smpl_backend import SMPLBody
    from d3human_addon.core.render.camera import Camera
    from d3human_addon.core.render.shading import (rasterize_mesh, render_face_labels,
                                                   render_normals, vertex_normals)

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    body = SMPLBody(model_path, kind="smpl")
    motion = standin_motion(frames, seed)
    with torch.no_grad():
        posed = body.forward(torch.from_numpy(motion["betas"]),
                             torch.from_numpy(motion["poses"]),
                             torch.from_numpy(motion["trans"])).verts     # (N, V, 3) world
    faces = body.faces
    cloth_faces = torch.from_numpy(garment_faces(body.skinning_weights().numpy(),
                                                 faces.numpy()))
    cloth = posed + GARMENT_EASE * vertex_normals(posed, faces)
    verts = torch.cat([posed, cloth], dim=1)
    all_faces = torch.cat([faces, cloth_faces + posed.shape[1]])
    labels = torch.cat([torch.ones(len(faces)), torch.full((len(cloth_faces),), 2.0)]).long()
    K, w2c = standin_camera(posed.reshape(-1, 3).numpy(), width, height)
    camera = Camera(torch.from_numpy(K).float(), torch.from_numpy(w2c).float(), width, height)
    with torch.no_grad():
        frags = rasterize_mesh(camera, verts, all_faces)
        label_images = render_face_labels(frags, labels).numpy().astype(np.uint8)
        normals = render_normals(frags, camera, verts).numpy()
    rng = np.random.default_rng(seed + 1)
    palette = np.array([[90, 110, 100], [205, 150, 120], [60, 90, 170]], np.float64)  # RGB
    for i in range(frames):
        name = f"{i:06d}.png"
        shade = np.clip(0.35 - 0.65 * normals[i, ..., 2], 0.2, 1.0)[..., None]
        rgb = palette[label_images[i]] * np.where(label_images[i, ..., None] > 0, shade, 1.0)
        rgb += rng.normal(0, 4, rgb.shape)
        _write_png(root / "images" / name, np.clip(rgb, 0, 255).astype(np.uint8)[..., ::-1])
        _write_png(root / "masks" / name, label_images[i])
    meta = {"format": "d3human-sequence", "version": 1, "fps": 30, "width": width,
            "height": height, "frames": frames, "body_model": "smpl"}
    (root / "sequence.json").write_text(json.dumps(meta))
    (root / "camera.json").write_text(json.dumps({"K": K.tolist(),
                                                  "world_to_camera": w2c.tolist()}))
    np.savez(root / "motion.npz", **motion)
    return root
