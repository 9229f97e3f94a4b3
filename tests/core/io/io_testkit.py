"""Builders of small, valid sequence folders (and their sources) for the core.io tests."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

WIDTH, HEIGHT, FRAMES = 64, 48, 6


def person_masks(width: int, height: int, index: int = 0):
    """(full, cloth, body) bool masks of an ellipse person; clothing is its upper part."""
    yy, xx = np.mgrid[0:height, 0:width]
    cx = width / 2 + (index % 3) - 1
    full = ((xx - cx) / (width * 0.25)) ** 2 + ((yy - height / 2) / (height * 0.4)) ** 2 <= 1
    cloth = full & (yy < height * 0.55)
    body = full & (yy >= height * 0.5)  # overlaps the clothing on a band of rows
    return full, cloth, body


def label_map(width: int, height: int, index: int = 0) -> np.ndarray:
    full, cloth, _ = person_masks(width, height, index)
    labels = np.zeros((height, width), np.uint8)
    labels[full] = 1
    labels[cloth] = 2
    return labels


def sphere_normals(width: int, height: int) -> np.ndarray:
    """(H, W, 3) unit normals of a sphere facing an OpenCV camera (n_z < 0)."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    x = (xx - width / 2) / (width * 0.6)
    y = (yy - height / 2) / (height * 0.6)
    z = -np.sqrt(np.clip(1 - x * x - y * y, 0.05, None))
    n = np.stack([x, y, z], axis=2)
    return (n / np.linalg.norm(n, axis=2, keepdims=True)).astype(np.float32)


def encode_normals_bgr(n: np.ndarray) -> np.ndarray:
    return np.rint((n + 1) * 127.5).astype(np.uint8)[:, :, ::-1].copy()


def rgb_frame(width: int, height: int, index: int) -> np.ndarray:
    rng = np.random.default_rng(index)
    image = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
    image[label_map(width, height, index) > 0] = (200, 120, 80)
    return image


def write_png(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", image)
    assert ok
    path.write_bytes(buf.tobytes())


def camera(width: int = WIDTH, height: int = HEIGHT):
    K = np.array([[60.0, 0.0, (width - 1) / 2], [0.0, 60.0, (height - 1) / 2], [0, 0, 1.0]])
    angle = np.radians(20)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]]
    T[:3, 3] = [0.1, -0.2, 3.0]
    return K, T


def motion(body_model: str, frames: int) -> dict:
    rng = np.random.default_rng(1)
    f32 = np.float32
    if body_model == "anny":
        pose = np.tile(np.eye(4, dtype=f32), (frames, 104, 1, 1))
        pose[:, 0, :3, 3] = rng.normal(size=(frames, 3))
        return {"body_model": np.array("anny"),
                "bone_labels": np.array([f"bone_{i:03d}" for i in range(104)]),
                "phenotype": np.full(6, 0.5, f32), "pose": pose}
    if body_model == "smpl":
        return {"body_model": np.array("smpl"), "gender": np.array("neutral"),
                "betas": rng.normal(size=10).astype(f32),
                "poses": rng.normal(0, 0.1, (frames, 72)).astype(f32),
                "trans": rng.normal(size=(frames, 3)).astype(f32)}
    sizes = {"global_orient": 3, "body_pose": 63, "jaw_pose": 3, "leye_pose": 3,
             "reye_pose": 3, "left_hand_pose": 45, "right_hand_pose": 45,
             "expression": 10, "transl": 3}
    out = {"body_model": np.array("smplx"), "betas": rng.normal(size=10).astype(f32)}
    out.update({k: rng.normal(0, 0.1, (frames, d)).astype(f32) for k, d in sizes.items()})
    return out


def make_sequence(root: Path, frames: int = FRAMES, width: int = WIDTH, height: int = HEIGHT,
                  body_model: str = "anny", normals: bool = True,
                  per_frame_camera: bool = False) -> Path:
    """Write a complete, valid sequence folder at `root` and return it."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    meta = {"format": "d3human-sequence", "version": 1, "fps": 30, "width": width,
            "height": height, "frames": frames, "body_model": body_model}
    (root / "sequence.json").write_text(json.dumps(meta))
    normal_bgr = encode_normals_bgr(sphere_normals(width, height))
    for i in range(frames):
        name = f"{i:06d}.png"
        write_png(root / "images" / name, rgb_frame(width, height, i)[:, :, ::-1])
        write_png(root / "masks" / name, label_map(width, height, i))
        if normals:
            write_png(root / "normals" / name, normal_bgr)
    K, T = camera(width, height)
    if per_frame_camera:
        cam = {"frames": [{"K": K.tolist(), "world_to_camera": T.tolist()}
                          for _ in range(frames)]}
    else:
        cam = {"K": K.tolist(), "world_to_camera": T.tolist()}
    (root / "camera.json").write_text(json.dumps(cam))
    np.savez(root / "motion.npz", **motion(body_model, frames))
    return root


def write_video(path: Path, frames: list[np.ndarray], fps: float = 25.0) -> Path:
    """Write RGB frames to a video with OpenCV (MJPG in .avi or mp4v in .mp4)."""
    height, width = frames[0].shape[:2]
    fourcc = cv2.VideoWriter_fourcc(*("mp4v" if path.suffix == ".mp4" else "MJPG"))
    writer = cv2.VideoWriter(str(path), fourcc, fps, (width, height))
    assert writer.isOpened(), "OpenCV cannot write test video"
    for frame in frames:
        writer.write(np.ascontiguousarray(frame[:, :, ::-1]))
    writer.release()
    return path


def numbered_frames(count: int, width: int, height: int) -> list[np.ndarray]:
    """RGB frames whose index can be read back after lossy coding: mean grey = 10 * i + 20."""
    return [np.full((height, width, 3), 10 * i + 20, np.uint8) for i in range(count)]
