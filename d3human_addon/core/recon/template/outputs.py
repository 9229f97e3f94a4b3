"""Write stage 1's result folder (DESIGN.md section 3) from plain arrays.

    template/cloth.ply, template/body.ply   canonical, metres
    skin.npz                               bone names, parents, rest joints, weights
    motion.npz, bones.npz                  the refined motion (shared/pose.py: write_motion)
    frames/{cloth,body}_NNNNNN.ply         posed by LBS, world space
    result.json                            config, timings per phase, final losses, checks
    previews/                              overlays on input frames, loss curves (PNG)
"""

from __future__ import annotations

import platform
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ...body.lbs import linear_blend_skinning
from ...io.atomic import save_npz
from ...io.layout import write_rgb_png
from ...io.ply import write_ply
from ...io.result import FRAMES_DIR, frame_mesh_path, sequence_reference, update_info
from ...render.camera import Camera
from ...render.shading import rasterize_mesh, render_face_labels
from ...version import __version__
from ..shared.reports import overlay_labels
from .extract import Templates


@dataclass(frozen=True)
class Rig:
    """The skeleton the weights refer to: bone_names (J,), parents (J,) int32 (-1 for the
    root), rest_joints (J, 3) float32 canonical metres."""

    bone_names: tuple[str, ...]
    parents: np.ndarray
    rest_joints: np.ndarray


@dataclass(frozen=True)
class RunRecord:
    """What result.json says about a stage's run: the sequence folder, body model name,
    frame count, device, resolved settings, timings, final losses."""

    sequence: Path
    body_model: str
    frames: int
    device: str
    config: dict
    timings: dict
    final_losses: dict


def write_templates(result_dir: Path, templates: Templates, rig: Rig) -> None:
    """template/{cloth,body}.ply and skin.npz."""
    write_ply(result_dir / "template" / "cloth.ply", templates.cloth_verts, templates.cloth_faces)
    write_ply(result_dir / "template" / "body.ply", templates.body_verts, templates.body_faces)
    save_npz(result_dir / "skin.npz", bone_names=np.asarray(rig.bone_names, dtype=np.str_),
             parents=np.asarray(rig.parents, np.int32),
             rest_joints=np.asarray(rig.rest_joints, np.float32),
             cloth_weights=templates.cloth_weights, body_weights=templates.body_weights,
             body_visible_faces=templates.body_visible)


def posed_frame(verts: np.ndarray | torch.Tensor, weights: np.ndarray | torch.Tensor,
                transform: torch.Tensor) -> np.ndarray:
    """(V, 3) float32 world vertices of canonical `verts` (V, 3) skinned with `weights`
    (V, J) by one frame's bone transforms `transform` (J, 4, 4)."""
    v = torch.as_tensor(verts, dtype=torch.float32)
    w = torch.as_tensor(weights, dtype=torch.float32)
    with torch.no_grad():
        return linear_blend_skinning(v, w, transform[None].float().cpu())[0].numpy()


def write_frames(result_dir: Path, templates: Templates, transforms: torch.Tensor,
                 keep: set[int] = frozenset()) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """frames/{cloth,body}_NNNNNN.ply for every frame of `transforms` (N, J, 4, 4), one frame
    at a time. Returns {frame: (cloth verts, body verts)} for the frames in `keep`."""
    kept = {}
    frames_dir = result_dir / FRAMES_DIR
    for i in range(transforms.shape[0]):
        cloth = posed_frame(templates.cloth_verts, templates.cloth_weights, transforms[i])
        body = posed_frame(templates.body_verts, templates.body_weights, transforms[i])
        write_ply(frame_mesh_path(frames_dir, "cloth", i), cloth, templates.cloth_faces)
        write_ply(frame_mesh_path(frames_dir, "body", i), body, templates.body_faces)
        if i in keep:
            kept[i] = (cloth, body)
    return kept


def write_overlays(result_dir: Path, templates: Templates,
                   posed: dict[int, tuple[np.ndarray, np.ndarray]], images: dict[int, np.ndarray],
                   cameras: dict[int, Camera]) -> list[Path]:
    """previews/overlay_NNNNNN.png: the input frame beside it with the posed clothing and
    body tinted, for each frame of `posed` ({frame: (cloth, body) verts}); `images` holds
    the (H, W, 3) uint8 inputs and `cameras` the single-view cameras at that size."""
    faces = np.concatenate([templates.body_faces,
                            templates.cloth_faces + len(templates.body_verts)]).astype(np.int64)
    labels = torch.from_numpy(np.concatenate([np.ones(len(templates.body_faces)),
                                              np.full(len(templates.cloth_faces), 2)])).long()
    paths = []
    for i, (cloth, body) in sorted(posed.items()):
        with torch.no_grad():
            frags = rasterize_mesh(cameras[i], torch.from_numpy(np.concatenate([body, cloth])),
                                   torch.from_numpy(faces))
            image_labels = render_face_labels(frags, labels)[0].numpy()
        image = images[i]
        panel = np.concatenate([image, overlay_labels(image, image_labels == 2,
                                                      image_labels == 1)], 1)
        path = result_dir / "previews" / f"overlay_{i:06d}.png"
        write_rgb_png(path, panel)
        paths.append(path)
    return paths


def write_template_record(result_dir: Path, record: RunRecord, meshes: dict) -> dict:
    """result.json after stage 1: the run's identity and software, the stage's settings,
    timings and final losses, and the mesh checks (`meshes`: only stage 1 writes them, so a
    re-run replaces them whole)."""
    return update_info(result_dir, {
        "sequence": sequence_reference(result_dir, record.sequence),
        "body_model": record.body_model, "frames": record.frames, "device": record.device,
        "software": {"d3human": __version__, "python": platform.python_version(),
                     "torch": torch.__version__, "numpy": np.__version__,
                     "threads": torch.get_num_threads()},
        "meshes": meshes,
    }, stage="template", config=record.config, timings=record.timings,
        final_losses=record.final_losses)
