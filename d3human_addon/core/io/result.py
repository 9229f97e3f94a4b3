"""Read a result folder (DESIGN.md section 3) into arrays for the scene builder.

Everything the Blender side needs comes from here, so it never reaches into the optimizer:
templates, skeleton and weights, per-frame bone transforms (from motion.npz through the
body model, the one source of the motion), optional per-frame detail offsets, and the
input camera and media of the sequence the result was made from.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .layout import load_npz
from .ply import read_mesh


@dataclass(frozen=True)
class ResultFolder:
    """A result folder's contents. Vertices in metres, canonical space; N frames, J bones.

    cloth_verts (Vc, 3) / cloth_faces (Fc, 3); body_verts (Vb, 3) / body_faces (Fb, 3);
    bone_names (J,); parents (J,) int, -1 for the root; rest_joints (J, 3);
    cloth_weights (Vc, J) / body_weights (Vb, J), rows summing to 1;
    bone_transforms (N, J, 4, 4) canonical -> posed world, float64;
    body_model: its name; shape (S,) its shape parameters (from motion.npz);
    cloth_detail (N, Vc, 3) / body_detail (N, Vb, 3): canonical offsets, or None;
    K (N, 3, 3) / world_to_camera (N, 4, 4) and width, height: the input camera, or None
    when the sequence folder is not available; media: the input video or first image.
    """

    path: Path
    cloth_verts: np.ndarray
    cloth_faces: np.ndarray
    body_verts: np.ndarray
    body_faces: np.ndarray
    bone_names: list[str]
    parents: np.ndarray
    rest_joints: np.ndarray
    cloth_weights: np.ndarray
    body_weights: np.ndarray
    bone_transforms: np.ndarray
    body_model: str
    shape: np.ndarray
    cloth_detail: np.ndarray | None
    body_detail: np.ndarray | None
    fps: float
    sequence: Path | None
    K: np.ndarray | None
    world_to_camera: np.ndarray | None
    width: int
    height: int
    media: Path | None

    @property
    def frames(self) -> int:
        return len(self.bone_transforms)


def posed_motion(motion_path: str | os.PathLike, shape: np.ndarray | None = None
                 ) -> tuple[np.ndarray, str, np.ndarray]:
    """Bone transforms (N, J, 4, 4) float64, body-model name and shape of a motion.npz;
    with `shape`, the same poses applied to another person of that body model."""
    import torch

    from ..body import load_body_model, load_motion

    motion = load_motion(motion_path)
    body = load_body_model(str(motion["body_model"]))
    params = body.params_from_motion(motion, str(motion_path))
    if shape is not None:
        params["shape"] = torch.as_tensor(shape, dtype=params["shape"].dtype)
    with torch.no_grad():
        out = body.forward(**params)
    return (out.bone_transforms.double().cpu().numpy(), body.name,
            params["shape"].detach().cpu().numpy())


def _sequence_of(path: Path, info: dict) -> Path | None:
    """The sequence folder named in result.json, or None when it is not reachable."""
    seq = info.get("sequence")
    if not seq:
        return None
    seq = Path(seq) if os.path.isabs(seq) else (path / seq)
    return seq if (seq / "sequence.json").is_file() else None


def load_result(path: str | os.PathLike) -> ResultFolder:
    """Read `path`; raises InputError naming the missing or malformed file."""
    path = Path(path)
    info_path = path / "result.json"
    if not info_path.is_file():
        raise InputError(f"{info_path}: not found (is {path} a result folder?)")
    try:
        info = json.loads(info_path.read_text())
    except ValueError as exc:
        raise InputError(f"{info_path}: not valid JSON ({exc})") from None
    cloth_v, cloth_f = read_mesh(path / "template" / "cloth.ply")
    body_v, body_f = read_mesh(path / "template" / "body.ply")
    skin = load_npz(path / "skin.npz")
    for key in ("bone_names", "parents", "rest_joints", "cloth_weights", "body_weights"):
        if key not in skin:
            raise InputError(f"{path / 'skin.npz'}: missing '{key}'")
    if len(skin["cloth_weights"]) != len(cloth_v) or len(skin["body_weights"]) != len(body_v):
        raise InputError(f"{path / 'skin.npz'}: weights do not match the template meshes")
    transforms, body_model, shape = posed_motion(path / "motion.npz")
    detail = load_npz(path / "detail.npz") if (path / "detail.npz").is_file() else {}
    seq = _sequence_of(path, info)
    K = w2c = media = None
    width = height = 0
    fps = 30.0
    if seq is not None:
        from .sequence import load_sequence

        sequence = load_sequence(seq, check=False)
        K, w2c = sequence.cameras()
        meta = json.loads((seq / "sequence.json").read_text())
        width, height, fps = int(meta["width"]), int(meta["height"]), float(meta["fps"])
        video = seq / "video.mp4"
        media = video if video.is_file() else seq / "images" / "000000.png"
    return ResultFolder(
        path=path, cloth_verts=cloth_v, cloth_faces=cloth_f, body_verts=body_v,
        body_faces=body_f, bone_names=[str(n) for n in skin["bone_names"]],
        parents=np.asarray(skin["parents"], np.int64),
        rest_joints=np.asarray(skin["rest_joints"], np.float64),
        cloth_weights=np.asarray(skin["cloth_weights"], np.float64),
        body_weights=np.asarray(skin["body_weights"], np.float64),
        bone_transforms=transforms, body_model=body_model, shape=shape, cloth_detail=detail.get("cloth_offsets"),
        body_detail=detail.get("body_offsets"), fps=fps, sequence=seq, K=K,
        world_to_camera=w2c, width=width, height=height, media=media)
