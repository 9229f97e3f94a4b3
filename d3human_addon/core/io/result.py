"""The result folder (DESIGN.md section 3): the one reader, and the small writers its stages
share.

Stage 2, the scene builder, eval and batch all read a result folder through `load_result`
(or `read_info` for result.json alone), so a missing or malformed file is always an
InputError naming it. Nothing here needs the body model: the per-frame bone transforms are
stored (bones.npz), so a result made with an SMPL file builds a scene without that file.

    result = load_result("RESULT")
    result.bone_transforms          # (N, J, 4, 4)
    result.template_settings        # stage 1's resolved settings, as a nested dict
"""

from __future__ import annotations

import os
import posixpath
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .atomic import save_npz, write_json
from .layout import MOTION_NPZ, SEQUENCE_JSON, load_npz, read_json, resolve_inside
from .ply import read_mesh

RESULT_FORMAT = "d3human-result"
RESULT_VERSION = 2          # 2: bones.npz and a relative sequence path
RESULT_JSON = "result.json"
BONES_NPZ = "bones.npz"
SKIN_NPZ = "skin.npz"
DETAIL_NPZ = "detail.npz"
FRAMES_DIR = "frames"
SKIN_KEYS = ("bone_names", "parents", "rest_joints", "cloth_weights", "body_weights")


@dataclass(frozen=True)
class ResultFolder:
    """A result folder's contents. Vertices in metres, canonical space; N frames, J bones.

    info: result.json as read. template_settings: stage 1's resolved settings (nested dict).
    cloth_verts (Vc, 3) / cloth_faces (Fc, 3); body_verts (Vb, 3) / body_faces (Fb, 3);
    bone_names (J,); parents (J,) int, -1 for the root; rest_joints (J, 3);
    cloth_weights (Vc, J) / body_weights (Vb, J), rows summing to 1;
    bone_transforms (N, J, 4, 4) float64, canonical -> posed world (bones.npz);
    body_model: its name; shape (S,) its shape parameters (motion.npz);
    cloth_detail (N, Vc, 3) / body_detail (N, Vb, 3): canonical offsets, or None;
    sequence: the sequence folder when reachable, else None; then K (N, 3, 3),
    world_to_camera (N, 4, 4), width, height, fps and media (the input video or first
    image) come from it (None / 0 / 30 without it).
    """

    path: Path
    info: dict
    template_settings: dict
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

    @property
    def motion_path(self) -> Path:
        return self.path / MOTION_NPZ


def read_info(path: str | os.PathLike) -> dict:
    """result.json of the result folder `path`. Raises InputError naming the file when it is
    missing, malformed or not a d3human result."""
    info_path = Path(path) / RESULT_JSON
    if not info_path.is_file():
        raise InputError(f"{info_path}: not found (is {path} a result folder?)")
    info = read_json(info_path, "result description")
    if not isinstance(info, dict) or info.get("format") != RESULT_FORMAT:
        raise InputError(f"{info_path}: not a d3human result (format must be "
                         f"{RESULT_FORMAT!r})")
    return info


def update_info(path: str | os.PathLike, changes: dict, stage: str | None = None,
                **stage_entries) -> dict:
    """Write result.json with `changes` on top of what is there (a new folder starts empty;
    an unreadable file is replaced); each `stage_entries` item (config=..., timings=...,
    final_losses=...) goes under its key's `stage` entry. Returns the written object."""
    info_path = Path(path) / RESULT_JSON
    info = {}
    if info_path.is_file():
        try:
            info = read_json(info_path, "result description")
        except InputError:
            info = {}
    if not isinstance(info, dict):
        info = {}
    info.update({"format": RESULT_FORMAT, "version": RESULT_VERSION}, **changes)
    for key, value in stage_entries.items():
        if not isinstance(info.get(key), dict):
            info[key] = {}   # a damaged entry is replaced, not written into
        info[key][stage] = value
    write_json(info_path, info)
    return info


def sequence_reference(result_dir: str | os.PathLike, sequence: str | os.PathLike) -> str:
    """How result.json names `sequence`: relative to the result folder when both share a
    parent folder (so the pair can move together), else absolute; '/' separators."""
    result_dir, sequence = Path(result_dir).resolve(), Path(sequence).resolve()
    if result_dir.parent == sequence or result_dir.parent in sequence.parents:
        return Path(os.path.relpath(sequence, result_dir)).as_posix()
    return str(sequence)


def sequence_of(path: str | os.PathLike, info: dict) -> Path | None:
    """The sequence folder result.json names, or None when it is not there. A relative name
    must stay inside the result folder's parent (a result from elsewhere cannot point the
    reader anywhere else); an absolute one is used as is."""
    path = Path(path)
    ref = info.get("sequence")
    if not isinstance(ref, str) or not ref:
        return None
    if os.path.isabs(ref):
        seq = Path(ref)
    else:
        inside_parent = posixpath.normpath(posixpath.join(path.resolve().name, ref))
        try:
            seq = resolve_inside(path.resolve().parent, inside_parent)
        except InputError:
            raise InputError(f"{path / RESULT_JSON}: 'sequence' {ref!r} points outside "
                             f"{path.resolve().parent}, the folder the result lives in") from None
    return seq if (seq / SEQUENCE_JSON).is_file() else None


def write_bones(path: str | os.PathLike, bone_transforms: np.ndarray) -> None:
    """bones.npz: the (N, J, 4, 4) per-frame bone transforms the frames were posed with."""
    save_npz(Path(path) / BONES_NPZ, bone_transforms=np.asarray(bone_transforms, np.float64))


def frame_mesh_path(frames_dir: str | os.PathLike, part: str, index: int) -> Path:
    """`frames_dir/{part}_NNNNNN.ply` for part 'cloth' or 'body': a result's frames/ (and a
    synthetic sequence's ground_truth/frames/, named the same way)."""
    return Path(frames_dir) / f"{part}_{index:06d}.ply"


def available_frames(frames_dir: str | os.PathLike) -> list[int]:
    """Frame indices for which both the cloth and the body mesh exist in `frames_dir`."""
    frames_dir = Path(frames_dir)
    if not frames_dir.is_dir():
        return []
    found = []
    for path in frames_dir.glob("body_*.ply"):
        stem = path.stem[len("body_"):]
        if stem.isdigit() and len(stem) == 6 \
                and frame_mesh_path(frames_dir, "cloth", int(stem)).is_file():
            found.append(int(stem))
    return sorted(found)


def _skin(path: Path, cloth_count: int, body_count: int) -> dict:
    skin = load_npz(path / SKIN_NPZ)
    for key in SKIN_KEYS:
        if key not in skin:
            raise InputError(f"{path / SKIN_NPZ}: missing '{key}'")
    if skin["bone_names"].ndim != 1 or skin["parents"].shape != skin["bone_names"].shape:
        raise InputError(f"{path / SKIN_NPZ}: 'bone_names' and 'parents' must be (J,) arrays")
    joints = len(skin["bone_names"])
    if skin["cloth_weights"].shape != (cloth_count, joints) \
            or skin["body_weights"].shape != (body_count, joints):
        raise InputError(f"{path / SKIN_NPZ}: weights do not match the template meshes and "
                         f"its {joints} bones")
    return skin


def _bones(path: Path, joints: int) -> np.ndarray:
    if not (path / BONES_NPZ).is_file():
        raise InputError(f"{path / BONES_NPZ}: not found; this result folder was written "
                         f"before bone transforms were stored: run `d3human reconstruct` on it "
                         f"once more (it adds the file without redoing finished stages)")
    transforms = load_npz(path / BONES_NPZ).get("bone_transforms")
    if transforms is None or transforms.ndim != 4 or transforms.shape[1:] != (joints, 4, 4):
        raise InputError(f"{path / BONES_NPZ}: 'bone_transforms' must be (N, {joints}, 4, 4)")
    return np.asarray(transforms, np.float64)


def _shape(path: Path, body_model: str) -> np.ndarray:
    motion = load_npz(path / MOTION_NPZ)
    key = "phenotype" if body_model == "anny" else "betas"
    if key not in motion:
        raise InputError(f"{path / MOTION_NPZ}: missing '{key}' for body model {body_model!r}")
    return np.asarray(motion[key], np.float32)


def _open_sequence(path: Path, seq: Path):
    """The sequence result.json names, for its cameras, size, fps and media. Its frames are
    not decoded (a scene is built on every Build Scene, Export and Swap): `Sequence` checks
    sequence.json's frame count against the image files before sizing anything."""
    from .sequence import load_sequence

    try:
        return load_sequence(seq, check=False)
    except InputError as exc:
        raise InputError(f"{path / RESULT_JSON}: its sequence {seq} is not usable: {exc}") \
            from None


def load_result(path: str | os.PathLike, with_sequence: bool = True) -> ResultFolder:
    """Read the result folder `path`; raises InputError naming the missing or malformed
    file.

    Args:
        with_sequence: open (and validate) the sequence result.json names, for its cameras,
            size, fps and media; False leaves them unset (a caller that has the sequence
            validated already, such as stage 2).
    """
    path = Path(path)
    info = read_info(path)
    config = info.get("config")
    template = config.get("template") if isinstance(config, dict) else None
    if not isinstance(template, dict):
        raise InputError(f"{path / RESULT_JSON}: no stage-1 settings (config.template); run "
                         f"the template stage first")
    body_model = info.get("body_model")
    if body_model not in ("anny", "smpl", "smplx"):
        raise InputError(f"{path / RESULT_JSON}: 'body_model' must be anny, smpl or smplx, "
                         f"got {body_model!r}")
    cloth_v, cloth_f = read_mesh(path / "template" / "cloth.ply")
    body_v, body_f = read_mesh(path / "template" / "body.ply")
    skin = _skin(path, len(cloth_v), len(body_v))
    transforms = _bones(path, len(skin["bone_names"]))
    detail = load_npz(path / DETAIL_NPZ) if (path / DETAIL_NPZ).is_file() else {}
    seq = sequence_of(path, info) if with_sequence else None
    K = w2c = media = None
    width = height = 0
    fps = 30.0
    if seq is not None:
        sequence = _open_sequence(path, seq)
        K, w2c = sequence.cameras()
        width, height, fps = sequence.width, sequence.height, sequence.fps
        video = seq / "video.mp4"
        media = video if video.is_file() else seq / "images" / "000000.png"
    return ResultFolder(
        path=path, info=info, template_settings=template, cloth_verts=cloth_v,
        cloth_faces=cloth_f, body_verts=body_v, body_faces=body_f,
        bone_names=[str(n) for n in skin["bone_names"]],
        parents=np.asarray(skin["parents"], np.int64),
        rest_joints=np.asarray(skin["rest_joints"], np.float64),
        cloth_weights=np.asarray(skin["cloth_weights"], np.float64),
        body_weights=np.asarray(skin["body_weights"], np.float64),
        bone_transforms=transforms, body_model=body_model, shape=_shape(path, body_model),
        cloth_detail=detail.get("cloth_offsets"), body_detail=detail.get("body_offsets"),
        fps=fps, sequence=seq, K=K, world_to_camera=w2c, width=width, height=height,
        media=media)
