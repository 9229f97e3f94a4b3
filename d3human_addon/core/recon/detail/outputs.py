"""Write stage 2's outputs into the result folder (DESIGN.md section 3) from plain arrays.

    detail.npz                    cloth_offsets (N, Vc, 3), body_offsets (N, Vb, 3) float32,
                                  canonical metres: frame t = LBS(template + offsets[t])
    frames/{cloth,body}_NNNNNN.ply  posed with detail (replacing stage 1's), world metres
    motion.npz, bones.npz         the motion refined further (only when refining)
    result.json                   config.detail, timings.detail, final_losses.detail,
                                  detail (per-frame errors, collision check, loss used), warnings
    previews/detail_normals_NNNNNN.png   input | template | detail normal maps
    previews/detail_errors.png           per-frame normal error, template vs detail
    previews/detail_losses.png           loss curves of stage 2
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ...io.atomic import save_npz
from ...io.layout import write_rgb_png
from ...io.ply import write_ply
from ...io.result import DETAIL_NPZ, FRAMES_DIR, frame_mesh_path, read_info, update_info
from ..shared.reports import plot_series
from .scene import LayeredTemplates


@dataclass(frozen=True)
class DetailRecord:
    """What result.json says about stage 2: resolved settings, timings, final losses, the
    working resolution, the normal loss used, per-frame errors ({"template", "detail"} ->
    {"normal_error_deg": [...], "iou": [...]}), the collision pass's counts, warnings."""

    config: dict
    timings: dict
    final_losses: dict
    frames: int
    resolution: int
    normal_loss: dict
    errors: dict
    collision: dict
    warnings: list[str]


def write_offsets(result_dir: Path, cloth_offsets: torch.Tensor,
                  body_offsets: torch.Tensor) -> None:
    save_npz(result_dir / DETAIL_NPZ,
             cloth_offsets=cloth_offsets.cpu().numpy().astype(np.float32),
             body_offsets=body_offsets.cpu().numpy().astype(np.float32))


@torch.no_grad()
def write_detail_frames(result_dir: Path, scene: LayeredTemplates, cloth_offsets: torch.Tensor,
                        body_offsets: torch.Tensor, transforms: torch.Tensor) -> None:
    """frames/{cloth,body}_NNNNNN.ply of every frame, posed with its offsets, one at a time."""
    cloth_faces = scene.cloth_faces.cpu().numpy().astype(np.int32)
    body_faces = scene.body_faces.cpu().numpy().astype(np.int32)
    frames_dir = result_dir / FRAMES_DIR
    for i in range(transforms.shape[0]):
        cloth, body = scene.posed((cloth_offsets[i:i + 1], body_offsets[i:i + 1]),
                                  transforms[i:i + 1])
        write_ply(frame_mesh_path(frames_dir, "cloth", i), cloth[0].cpu().numpy(), cloth_faces)
        write_ply(frame_mesh_path(frames_dir, "body", i), body[0].cpu().numpy(), body_faces)


def write_detail_previews(result_dir: Path, normal_maps: dict[int, np.ndarray],
                          errors: dict) -> list[Path]:
    """previews/detail_normals_NNNNNN.png of `normal_maps` ({frame: (H, 3W, 3) uint8}) and
    previews/detail_errors.png of the per-frame normal errors (when there are any)."""
    paths = []
    for i, panel in sorted(normal_maps.items()):
        path = result_dir / "previews" / f"detail_normals_{i:06d}.png"
        write_rgb_png(path, panel)
        paths.append(path)
    if errors["template"]["normal_error_deg"]:
        path = result_dir / "previews" / "detail_errors.png"
        write_rgb_png(path, plot_series(
            {"template normal error (deg)": errors["template"]["normal_error_deg"],
             "detail normal error (deg)": errors["detail"]["normal_error_deg"]},
            "per-frame normal error"))
        paths.append(path)
    return paths


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def write_detail_record(result_dir: Path, record: DetailRecord) -> dict:
    """result.json after stage 2 (stage 1's entries kept; earlier stage-2 warnings replaced)."""
    errors = record.errors
    earlier = read_info(result_dir).get("warnings", [])
    warnings = [w for w in earlier if not w.startswith("detail:")] + record.warnings
    return update_info(result_dir, {
        "detail": {
            "frames": record.frames, "resolution": record.resolution,
            "normal_loss": record.normal_loss,
            "normal_error_deg": {k: _mean(v["normal_error_deg"]) for k, v in errors.items()},
            "iou": {k: _mean(v["iou"]) for k, v in errors.items()},
            "per_frame": errors, "collision": record.collision, "offsets_file": DETAIL_NPZ},
        "warnings": warnings,
    }, stage="detail", config=record.config, timings=record.timings,
        final_losses=record.final_losses)
