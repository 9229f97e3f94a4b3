"""Writing prepare's results into the (temporary) sequence folder.

images/ (already written by the video importer; renumbered when frames are dropped),
masks/ (labels 0/1/2), motion.npz (anny: phenotype, local-ref pose per frame), previews/.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from ..body import save_motion
from ..io import layout as L
from . import landmarks as LM
from .overlays import preview_frame, write_previews

PREVIEWS = "previews"


def renumber_images(folder: Path, keep: np.ndarray) -> None:
    """Delete the dropped frames of folder/images and renumber the kept ones from 0."""
    images = folder / L.IMAGES
    for k in np.flatnonzero(~keep):
        (images / L.frame_name(int(k))).unlink()
    for new, k in enumerate(np.flatnonzero(keep)):
        if new != k:
            os.replace(images / L.frame_name(int(k)), images / L.frame_name(new))


def motion_arrays(fit, body, rig) -> dict[str, np.ndarray]:
    """motion.npz arrays (DESIGN.md section 3, anny) of every fitted frame."""
    with torch.no_grad():
        pose = body.pose_from_rotations(rig.full_rotations(fit.rotations), fit.translation,
                                        shape=fit.phenotype)
    return {"bone_labels": list(body.bone_names),
            "phenotype": fit.phenotype.numpy().astype(np.float32),
            "pose": pose.numpy().astype(np.float32)}


def write_outputs(folder: Path, frames, labels: np.ndarray, keep: np.ndarray, fit, body, rig,
                  maps, face_part: np.ndarray, det, settings, progress) -> None:
    """Write masks/, motion.npz and previews/ for the kept frames; renumber images/."""
    folder = Path(folder)
    renumber_images(folder, keep)
    masks = folder / L.MASKS
    masks.mkdir()
    kept = np.flatnonzero(keep)
    for new, k in enumerate(kept):
        progress.step("report", new, len(kept), "write masks")
        L.write_png(masks / L.frame_name(new), labels[k])
    arrays = motion_arrays(fit, body, rig)
    arrays["pose"] = arrays["pose"][kept]
    save_motion(folder / L.MOTION_NPZ, "anny", **arrays)
    if not settings.previews:
        return
    previews = {}
    size = labels.shape[1:]
    for new, k in enumerate(kept):
        if new % settings.preview_every:
            continue
        parts = maps.frame_parts(face_part, int(k), size)
        previews[new] = preview_frame(frames[k], labels[k], parts,
                                      det.landmarks[k][LM.MEDIAPIPE_INDEX],
                                      det.visibility[k][LM.MEDIAPIPE_INDEX],
                                      maps.landmarks[k])
    write_previews(folder / PREVIEWS, previews)
