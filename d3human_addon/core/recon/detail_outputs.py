"""Write stage 2's outputs into the result folder (DESIGN.md section 3).

    detail.npz                    cloth_offsets (N, Vc, 3), body_offsets (N, Vb, 3) float32,
                                  canonical metres: frame t = LBS(template + offsets[t])
    frames/{cloth,body}_NNNNNN.ply  posed with detail (replacing stage 1's), world metres
    motion.npz                    the motion refined further (only when refining)
    result.json                   config.detail, timings.detail, final_losses.detail,
                                  detail (per-frame errors, collision check, loss used), warnings
    previews/detail_normals_NNNNNN.png   input | template | detail normal maps
    previews/detail_errors.png           per-frame normal error, template vs detail
    previews/detail_losses.png           loss curves of stage 2
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from ..body.motion import load_motion, save_motion
from ..body.sdf import BodySDF
from ..errors import InputError
from ..io.atomic import save_npz, write_json
from .job import Event
from .outputs import _write_png, motion_arrays, write_ply

COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
          (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
RESOLVE_PASSES = 8     # 3 pushes, 4 placements, then one search along the normal
PUSH_PASSES = 3
RAY_REACH = 0.03       # metres searched along the normal in the last pass
RAY_STEP = 0.001


def resolve_penetrations(stage, cloth_offsets: torch.Tensor, body_offsets: torch.Tensor,
                         transforms: torch.Tensor, clearance: float) -> dict:
    """Move clothing vertices nearer than `clearance` to the body (exact body SDF, every
    frame) out, editing the canonical offsets in place so that frames stay LBS(template +
    offsets). The first passes push each vertex by its missing distance along the nearest
    body point's pseudo-normal; the vertices still bad are then placed at `clearance` from
    that point along it: in creases (armpits, crotch) the pseudo-normal is not along the
    vertex's offset from the point, and a push by the distance can land inside again. The
    last pass searches along the normal for the first point clear of the body (`_ray_out`).
    Returns counts for result.json."""
    stats = {"inside_before": 0, "closer_than_clearance_before": 0, "min_distance_mm_before":
             None, "inside_after": 0, "min_distance_mm_after": None, "clearance_mm":
             clearance * 1e3}
    faces = stage.body_faces_np
    weights = stage.cloth_weights
    for f in range(cloth_offsets.shape[0]):
        T = transforms[f:f + 1]
        body = stage.body.skin(stage.body_verts + body_offsets[f], stage.body_weights, T)[0]
        try:
            sdf = BodySDF(body.cpu().numpy(), faces)
        except InputError as exc:
            stage.warnings.append(f"detail: collision check skipped ({exc})")
            return stats
        blend = (weights @ T[0, :, :3, :3].reshape(-1, 9)).reshape(-1, 3, 3)     # (Vc, 3, 3)
        for attempt in range(RESOLVE_PASSES + 1):
            cloth = stage.body.skin(stage.cloth_verts + cloth_offsets[f], weights, T)[0]
            pts = cloth.cpu().numpy().astype(np.float64)
            near = sdf.proximity.query(pts)
            normal = sdf.pseudo_normals(near.face, near.feature)
            normal /= np.linalg.norm(normal, axis=1, keepdims=True).clip(1e-12)
            d = np.where(np.einsum("ij,ij->i", pts - near.point, normal) < 0, -near.distance,
                         near.distance)
            if attempt == 0:
                stats["inside_before"] += int((d < 0).sum())
                stats["closer_than_clearance_before"] += int((d < clearance).sum())
                low = float(d.min()) * 1e3
                stats["min_distance_mm_before"] = min(low, stats["min_distance_mm_before"]
                                                      if stats["min_distance_mm_before"]
                                                      is not None else low)
            bad = np.nonzero(d < clearance)[0]
            if len(bad) == 0 or attempt == RESOLVE_PASSES:
                break
            # A tiny extra margin, so round-off cannot leave a vertex just under the clearance.
            if attempt < PUSH_PASSES:
                move = (clearance - d[bad] + 1e-5)[:, None] * normal[bad]
            elif attempt < RESOLVE_PASSES - 1:
                move = near.point[bad] + (clearance + 1e-5) * normal[bad] - pts[bad]
            else:
                move = _ray_out(sdf, pts[bad], near.point[bad], normal[bad], clearance)
            move = torch.from_numpy(move).float().to(cloth_offsets.device)
            idx = torch.from_numpy(bad).to(cloth_offsets.device)
            canon = torch.linalg.solve(blend[idx], move[..., None])[..., 0]
            cloth_offsets[f, idx] += canon
        stats["inside_after"] += int((d < 0).sum())
        low = float(d.min()) * 1e3
        stats["min_distance_mm_after"] = min(low, stats["min_distance_mm_after"]
                                             if stats["min_distance_mm_after"] is not None
                                             else low)
    return stats


def _ray_out(sdf: BodySDF, pts: np.ndarray, foot: np.ndarray, normal: np.ndarray,
             clearance: float) -> np.ndarray:
    """Moves for the vertices the placements left too close: the first point along the
    nearest body point's pseudo-normal that is `clearance` outside the body. Where two parts
    of the posed body touch (an arm pressed to the torso), the point `clearance` out of one
    surface is inside the other; further along the ray it is outside both. Vertices with no
    such point within RAY_REACH do not move."""
    steps = clearance + 1e-5 + np.arange(0.0, RAY_REACH, RAY_STEP)
    cand = foot[:, None, :] + steps[None, :, None] * normal[:, None, :]        # (B, S, 3)
    ok = sdf(cand.reshape(-1, 3)).reshape(cand.shape[:2]) >= clearance
    first = np.where(ok.any(1), ok.argmax(1), -1)
    rows = np.arange(len(pts))
    return np.where((first >= 0)[:, None], cand[rows, first.clip(0)] - pts, 0.0)


@torch.no_grad()
def frame_errors(stage, cloth_offsets, body_offsets, transforms, chunk: int = 4) -> dict:
    """Per frame: mean angular error of the rendered normals (degrees, person pixels with a
    target normal that the rendering covers) and silhouette IoU against the person mask."""
    t = stage.targets
    angle, iou = [], []
    for start in range(0, t.frames, chunk):
        frames = torch.arange(start, min(start + chunk, t.frames), device=stage.device)
        cloth, body, _ = stage.posed(frames, (cloth_offsets[frames], body_offsets[frames]),
                                     transforms[frames])
        images = stage.render(frames, cloth, body)
        covered = images["frags"].mask
        person = t.person[frames] > 0.5
        inter = (covered & person).flatten(1).sum(1).float()
        union = (covered | person).flatten(1).sum(1).float().clamp_min(1)
        iou += (inter / union).tolist()
        if t.normals is None:
            continue
        valid = covered & person & t.normal_valid[frames]
        cos = (images["normals"] * t.normals[frames]).sum(-1).clamp(-1, 1)
        deg = torch.rad2deg(torch.arccos(cos))
        angle += ((deg * valid).flatten(1).sum(1) / valid.flatten(1).sum(1).clamp_min(1)).tolist()
    return {"normal_error_deg": angle, "iou": iou}


def plot_series(series: dict[str, list[float]], title: str, log: bool = False,
                size: tuple[int, int] = (720, 400)) -> np.ndarray:
    """(H, W, 3) uint8 RGB line plot of named series over their index. With `log`, each
    series is log10-scaled to its own range (convergence shape, not magnitude); otherwise all
    share one linear axis starting at 0."""
    W, H = size
    canvas = np.full((H, W, 3), 255, np.uint8)
    margin = 40
    cv2.putText(canvas, title, (margin, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1,
                cv2.LINE_AA)
    clean = {k: np.asarray(v, np.float64) for k, v in series.items() if len(v) >= 2}
    top = max([np.nanmax(v) for v in clean.values()] + [1e-9])
    for row, (name, y) in enumerate(clean.items()):
        ok = np.isfinite(y) & ((y > 0) if log else True)
        if ok.sum() < 2:
            continue
        if log:
            v = np.log10(y[ok])
            lo, hi = v.min(), max(v.max(), v.min() + 1e-6)
        else:
            v, lo, hi = y[ok], 0.0, top
        xs = margin + np.nonzero(ok)[0] / max(len(y) - 1, 1) * (W - 2 * margin)
        ys = H - margin - (v - lo) / (hi - lo) * (H - 2 * margin - 20)
        color = COLORS[row % len(COLORS)]
        cv2.polylines(canvas, [np.stack([xs, ys], 1).round().astype(np.int32)], False, color, 1,
                      cv2.LINE_AA)
        cv2.putText(canvas, f"{name} {y[ok][-1]:.3g}", (margin + 5, 36 + 14 * row),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, color, 1, cv2.LINE_AA)
    if not log:
        cv2.putText(canvas, f"0 .. {top:.3g}", (5, H - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 0, 0), 1, cv2.LINE_AA)
    return canvas


def _normal_rgb(n: torch.Tensor) -> np.ndarray:
    rgb = ((n + 1) * 0.5 * (n.norm(dim=-1, keepdim=True) > 0.5)).clamp(0, 1)
    return (rgb.cpu().numpy() * 255).astype(np.uint8)


@torch.no_grad()
def write_previews(stage, cloth_offsets, body_offsets, transforms, errors: dict,
                   result_dir: Path) -> list[Path]:
    t = stage.targets
    paths = []
    count = min(stage.settings.previews, t.frames) if t.normals is not None else 0
    picks = np.unique(np.linspace(0, t.frames - 1, max(count, 1)).round().astype(int))
    for i in picks.tolist() if count else []:
        frame = torch.tensor([i], device=stage.device)
        panels = [_normal_rgb(t.normals[i] * t.normal_valid[i][..., None])]
        for which in ("template", "detail"):
            offsets = (cloth_offsets[frame], body_offsets[frame])
            if which == "template":
                offsets = tuple(torch.zeros_like(o) for o in offsets)
            T = transforms if which == "detail" else stage.base_transforms
            cloth, body, _ = stage.posed(frame, offsets, T[frame])
            panels.append(_normal_rgb(stage.render(frame, cloth, body)["normals"][0]))
        path = result_dir / "previews" / f"detail_normals_{i:06d}.png"
        _write_png(path, np.concatenate(panels, 1))
        paths.append(path)
    if errors["template"]["normal_error_deg"]:
        path = result_dir / "previews" / "detail_errors.png"
        _write_png(path, plot_series(
            {"template normal error (deg)": errors["template"]["normal_error_deg"],
             "detail normal error (deg)": errors["detail"]["normal_error_deg"]},
            "per-frame normal error"))
        paths.append(path)
    if stage.history:
        from .detail import LOSS_NAMES

        data = np.asarray(stage.history, np.float64)
        path = result_dir / "previews" / "detail_losses.png"
        _write_png(path, plot_series({k: data[:, j].tolist() for j, k in enumerate(LOSS_NAMES)},
                                     "stage 2 losses (log, each to its own range)", log=True))
        paths.append(path)
    return paths


def write_detail_result(stage, result_dir: Path, emit) -> dict:
    """Everything stage 2 writes, after its last step."""
    started = time.perf_counter()
    n = stage.targets.frames
    with torch.no_grad():
        cloth_off, body_off = stage.model.all_offsets()
        transforms = stage.refiner.bone_transforms(torch.arange(n, device=stage.device))
    clearance = stage.settings.collision.resolve
    collision = (resolve_penetrations(stage, cloth_off, body_off, transforms, clearance)
                 if clearance > 0 else {})
    zeros = (torch.zeros_like(cloth_off), torch.zeros_like(body_off))
    errors = {"template": frame_errors(stage, *zeros, stage.base_transforms),
              "detail": frame_errors(stage, cloth_off, body_off, transforms)}
    save_npz(result_dir / "detail.npz", cloth_offsets=cloth_off.cpu().numpy().astype(np.float32),
             body_offsets=body_off.cpu().numpy().astype(np.float32))
    with torch.no_grad():
        for i in range(n):
            frame = torch.tensor([i], device=stage.device)
            cloth, body, _ = stage.posed(frame, (cloth_off[frame], body_off[frame]),
                                         transforms[frame])
            write_ply(result_dir / "frames" / f"cloth_{i:06d}.ply", cloth[0].cpu().numpy(),
                      stage.cloth_faces_np)
            write_ply(result_dir / "frames" / f"body_{i:06d}.ply", body[0].cpu().numpy(),
                      stage.body_faces_np)
    if stage.refining:
        original = load_motion(result_dir / "motion.npz")
        save_motion(result_dir / "motion.npz", stage.body.name,
                    **motion_arrays(stage.body, stage.refiner.refined_motion(), original))
    for path in write_previews(stage, cloth_off, body_off, transforms, errors, result_dir):
        emit(Event("preview", stage=stage.name, path=str(path)))
    timings = dict(stage.timings, finish_s=time.perf_counter() - started)
    timings["total_s"] = timings["setup_s"] + timings["optimize_s"] + timings["finish_s"]
    timings["steps"] = stage.total_steps
    timings["s_per_step"] = stage.timings["optimize_s"] / max(stage.total_steps, 1)
    return _write_result_json(stage, result_dir, timings, errors, collision)


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _write_result_json(stage, result_dir: Path, timings, errors, collision) -> dict:
    path = result_dir / "result.json"
    try:
        result = json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, ValueError):
        result = {}
    result.setdefault("config", {})["detail"] = stage.settings.to_dict()
    result.setdefault("timings", {})["detail"] = timings
    result.setdefault("final_losses", {})["detail"] = stage.final_losses()
    result["detail"] = {
        "frames": stage.targets.frames, "resolution": stage.resolution,
        "normal_loss": stage.normal_info,
        "normal_error_deg": {k: _mean(v["normal_error_deg"]) for k, v in errors.items()},
        "iou": {k: _mean(v["iou"]) for k, v in errors.items()},
        "per_frame": errors, "collision": collision,
        "offsets_file": "detail.npz"}
    warnings = [w for w in result.get("warnings", []) if not w.startswith("detail:")]
    result["warnings"] = warnings + stage.warnings
    write_json(path, result)
    return result
