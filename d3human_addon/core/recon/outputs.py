"""Write stage 1's result folder (DESIGN.md section 3).

    template/cloth.ply, template/body.ply   canonical, metres
    skin.npz                               bone names, parents, rest joints, weights
    motion.npz                             the refined motion, in the body model's format
    frames/{cloth,body}_NNNNNN.ply         posed by LBS, world space
    result.json                            config, timings per phase, final losses, checks
    previews/                              overlays on input frames, loss curves (PNG)
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from ..body.motion import save_motion
from ..io.atomic import save_npz, write_bytes, write_json
from ..io.ply import write_ply
from .job import Event

RESULT_FORMAT = "d3human-result"
RESULT_VERSION = 1
# Overlay colours (RGB) of the previews.
CLOTH_RGB = np.array([150, 90, 220], np.float32)
BODY_RGB = np.array([240, 170, 90], np.float32)


def motion_arrays(body, refined: dict, original: dict) -> dict:
    """The refined motion as motion.npz keys of `body.name` (DESIGN.md section 3)."""
    pose = refined["pose"].cpu().numpy()
    shape = refined["shape"].cpu().numpy()
    trans = refined["translation"].cpu().numpy()
    if body.name == "anny":
        return {"bone_labels": list(body.bone_names), "phenotype": shape, "pose": pose}
    out = {k: v for k, v in original.items() if k != "body_model"}
    if body.name == "smpl":
        out.update(betas=shape, poses=pose.reshape(len(pose), -1), trans=trans)
    else:
        pose = pose.reshape(len(pose), -1, 3)
        out.update(betas=shape, global_orient=pose[:, 0], body_pose=pose[:, 1:22].reshape(
            len(pose), -1), transl=trans)
    return out


def _posed_frames(body, weights: np.ndarray, verts: np.ndarray,
                  transforms: torch.Tensor) -> list[np.ndarray]:
    w = torch.from_numpy(weights)
    v = torch.from_numpy(verts)
    return [body.skin(v, w, transforms[i:i + 1].cpu())[0].numpy()
            for i in range(transforms.shape[0])]


def write_result(stage, result_dir: Path, emit) -> dict:
    """Extract the templates of a finished TemplateStage and write the result folder."""
    from ..body.motion import load_motion
    from .extract import extract_templates

    started = time.perf_counter()
    templates = extract_templates(stage)
    extract_s = time.perf_counter() - started
    write_start = time.perf_counter()
    body, n = stage.body, stage.targets.frames
    write_ply(result_dir / "template" / "cloth.ply", templates.cloth_verts, templates.cloth_faces)
    write_ply(result_dir / "template" / "body.ply", templates.body_verts, templates.body_faces)
    _, rest_joints = body.canonical(stage.refiner.shape())
    save_npz(result_dir / "skin.npz", bone_names=np.asarray(body.bone_names, dtype=np.str_),
             parents=body.parents.cpu().numpy().astype(np.int32),
             rest_joints=rest_joints.detach().cpu().numpy().astype(np.float32),
             cloth_weights=templates.cloth_weights, body_weights=templates.body_weights,
             body_visible_faces=templates.body_visible)
    refined = stage.refiner.refined_motion()
    original = load_motion(stage.seq.path / "motion.npz")
    save_motion(result_dir / "motion.npz", body.name, **motion_arrays(body, refined, original))
    with torch.no_grad():
        transforms = stage.refiner.bone_transforms(torch.arange(n)).detach()
    cloth_frames = _posed_frames(body, templates.cloth_weights, templates.cloth_verts, transforms)
    body_frames = _posed_frames(body, templates.body_weights, templates.body_verts, transforms)
    for i in range(n):
        write_ply(result_dir / "frames" / f"cloth_{i:06d}.ply", cloth_frames[i],
                  templates.cloth_faces)
        write_ply(result_dir / "frames" / f"body_{i:06d}.ply", body_frames[i],
                  templates.body_faces)
    previews = write_previews(stage, templates, cloth_frames, body_frames, result_dir)
    for path in previews:
        emit(Event("preview", stage=stage.name, path=str(path)))
    timings = dict(stage.timings, extract_s=extract_s, write_s=time.perf_counter() - write_start)
    timings["total_s"] = sum(timings.values())
    timings["steps"] = stage.total_steps
    timings["s_per_step"] = stage.timings["optimize_s"] / max(stage.total_steps, 1)
    return _write_result_json(stage, templates, timings, result_dir)


def _write_result_json(stage, templates, timings: dict, result_dir: Path) -> dict:
    path = result_dir / "result.json"
    result = {}
    if path.is_file():
        try:
            result = json.loads(path.read_text())
        except (OSError, ValueError):
            result = {}
    import d3human_addon

    result.update({
        "format": RESULT_FORMAT, "version": RESULT_VERSION,
        "sequence": str(stage.seq.path.resolve()), "body_model": stage.body.name,
        "frames": stage.targets.frames, "device": str(stage.device),
        "software": {"d3human": getattr(d3human_addon, "__version__", "0.1.0"),
                     "python": platform.python_version(), "torch": torch.__version__,
                     "numpy": np.__version__, "threads": torch.get_num_threads()},
    })
    result.setdefault("config", {})["template"] = stage.settings.to_dict()
    result.setdefault("timings", {})["template"] = timings
    result.setdefault("final_losses", {})["template"] = stage.final_losses()
    result.setdefault("meshes", {}).update(templates.stats)
    write_json(path, result)
    return result


def _overlay(image: np.ndarray, cloth_mask: np.ndarray, body_mask: np.ndarray) -> np.ndarray:
    out = image.astype(np.float32)
    for mask, rgb in ((body_mask, BODY_RGB), (cloth_mask, CLOTH_RGB)):
        out[mask] = 0.45 * out[mask] + 0.55 * rgb
    return np.clip(out, 0, 255).astype(np.uint8)


def write_previews(stage, templates, cloth_frames, body_frames, result_dir: Path) -> list[Path]:
    """Overlays of the posed templates on a few input frames, and the loss curves."""
    from ..render.shading import rasterize_mesh, render_face_labels

    count = min(stage.settings.extract.previews, stage.targets.frames)
    picks = np.unique(np.linspace(0, stage.targets.frames - 1, count).round().astype(int))
    paths = []
    for i in picks.tolist() if count > 0 else []:
        verts = np.concatenate([body_frames[i], cloth_frames[i]])
        faces = np.concatenate([templates.body_faces, templates.cloth_faces + len(body_frames[i])])
        labels = np.concatenate([np.ones(len(templates.body_faces)),
                                 np.full(len(templates.cloth_faces), 2)])
        camera = stage.targets.camera[i].to("cpu")
        with torch.no_grad():
            frags = rasterize_mesh(camera, torch.from_numpy(verts).float(),
                                   torch.from_numpy(faces.astype(np.int64)))
            image_labels = render_face_labels(frags, torch.from_numpy(labels).long())[0].numpy()
        image = (stage.targets.image[i].cpu().numpy() * 255).round().astype(np.uint8)
        panel = np.concatenate([image, _overlay(image, image_labels == 2, image_labels == 1)], 1)
        path = result_dir / "previews" / f"overlay_{i:06d}.png"
        _write_png(path, panel)
        paths.append(path)
    if stage.history:
        path = result_dir / "previews" / "losses.png"
        _write_png(path, loss_curves(stage.history))
        paths.append(path)
    return paths


def _write_png(path: Path, rgb: np.ndarray) -> None:
    ok, data = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if ok:
        write_bytes(path, data.tobytes())


def loss_curves(history: list[list[float]], size: tuple[int, int] = (720, 400)) -> np.ndarray:
    """(H, W, 3) uint8 RGB plot of every non-zero loss over the steps, log scale, per-term
    normalized to its own range (a picture of convergence, not of magnitudes)."""
    from .template import LOSS_NAMES

    W, H = size
    canvas = np.full((H, W, 3), 255, np.uint8)
    data = np.asarray(history, np.float64)
    colors = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
              (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34)]
    margin, row = 40, 0
    for k, name in enumerate(LOSS_NAMES):
        y = data[:, k]
        ok = np.isfinite(y) & (y > 0)
        if ok.sum() < 2:
            continue
        logy = np.log10(y[ok])
        lo, hi = logy.min(), max(logy.max(), logy.min() + 1e-6)
        xs = margin + np.nonzero(ok)[0] / max(len(y) - 1, 1) * (W - 2 * margin)
        ys = H - margin - (logy - lo) / (hi - lo) * (H - 2 * margin)
        points = np.stack([xs, ys], 1).round().astype(np.int32)
        cv2.polylines(canvas, [points], False, colors[k % len(colors)], 1, cv2.LINE_AA)
        cv2.putText(canvas, f"{name} {y[ok][-1]:.3g}", (margin + 5, 15 + 14 * row),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, colors[k % len(colors)], 1, cv2.LINE_AA)
        row += 1
    return canvas
