"""The image-side stages of `prepare_sequence`: person masks, body maps, parsing passes."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from . import landmarks as LM
from . import parsing as P
from .body_render import CropView, face_parts, render_face_ids
from .detect import Detections
from .fit import BodyFitter
from .person_mask import refine_person_mask
from .progress import Progress

ANALYSIS_SIDE = 192     # crop resolution of the body renders used by parsing and the report


def person_masks(frames: list[np.ndarray], det: Detections, progress: Progress) -> np.ndarray:
    """(N, H, W) bool person masks (MediaPipe's, edges moved by the frame's colours)."""
    out = []
    for i, rgb in enumerate(frames):
        progress.step("masks", i, len(frames))
        if not det.detected[i]:
            out.append(np.zeros(rgb.shape[:2], bool))
            continue
        lm = det.landmarks[i][det.visibility[i] > 0.8]
        out.append(refine_person_mask(rgb, det.person_prob[i].astype(np.float32) / 255.0, lm))
    return np.stack(out)


def person_boxes(masks: np.ndarray, det: Detections) -> np.ndarray:
    """(N, 4) float (x0, y0, x1, y1) around each mask and its visible landmarks."""
    boxes = np.zeros((len(masks), 4))
    for i, m in enumerate(masks):
        ys, xs = np.nonzero(m)
        lm = det.landmarks[i][det.visibility[i] > 0.5]
        px = np.concatenate([xs, lm[:, 0]]) if len(lm) else xs
        py = np.concatenate([ys, lm[:, 1]]) if len(lm) else ys
        if len(px) == 0:
            h, w = m.shape
            boxes[i] = (0, 0, w, h)
        else:
            boxes[i] = (px.min(), py.min(), px.max() + 1, py.max() + 1)
    return boxes


def person_heights(masks: np.ndarray) -> np.ndarray:
    """(N,) float32 pixel height of each person mask (0 when empty)."""
    rows = masks.any(axis=2)
    out = np.zeros(len(masks), np.float32)
    for i, r in enumerate(rows):
        ys = np.flatnonzero(r)
        out[i] = ys[-1] - ys[0] + 1 if len(ys) else 0
    return out


@dataclass
class BodyMaps:
    """The fitted body rendered in analysis crops.

    view: CropView; face_ids: (N, h, w) int64 (-1 = no body); landmarks: (N, L, 2) px of
    the fitted body's landmarks in the frames.
    """

    view: CropView
    face_ids: np.ndarray
    landmarks: np.ndarray

    def frame_parts(self, face_part: np.ndarray, i: int, size: tuple[int, int]) -> np.ndarray:
        """(H, W) uint8 part ids (0 = none) of frame i at frame resolution (nearest)."""
        table = np.concatenate([[0], face_part]).astype(np.uint8)
        return self.view.uncrop(table[self.face_ids[i] + 1], i, size, cv2.INTER_NEAREST)

    def frame_face_values(self, values: np.ndarray, i: int, size: tuple[int, int]) -> np.ndarray:
        """(H, W) float32: per-face `values` (F,) under frame i's pixels, 0 off the body."""
        ids = self.face_ids[i]
        crop = np.where(ids >= 0, values[np.maximum(ids, 0)], 0.0).astype(np.float32)
        return self.view.uncrop(crop, i, size, cv2.INTER_LINEAR)


def render_body_maps(fitter: BodyFitter, boxes: np.ndarray, size: tuple[int, int],
                     progress: Progress, stage: str, batch: int = 16) -> BodyMaps:
    """Render the fitted body's face ids into crops around `boxes` (N, 4)."""
    with torch.no_grad():
        T, rest, _ = fitter.posed()
        lm2d = fitter.project(fitter.rig.landmarks(T, rest)).numpy()
    lo = np.minimum(boxes[:, :2], np.nanmin(lm2d, axis=1))
    hi = np.maximum(boxes[:, 2:], np.nanmax(lm2d, axis=1) + 1)
    lo = np.clip(lo, -0.5 * size[1], 1.5 * size[1])
    hi = np.clip(hi, -0.5 * size[1], 1.5 * size[1])
    view = CropView.around(np.concatenate([lo, hi], 1), max_side=ANALYSIS_SIDE)
    ids = []
    n = len(boxes)
    for start in range(0, n, batch):
        progress.step(stage, start, n, "render body")
        idx = np.arange(start, min(n, start + batch))
        with torch.no_grad():
            T, rest, _ = fitter.posed(torch.as_tensor(idx))
            verts = fitter.rig.verts(T, rest)
        camera = view.camera(fitter.inputs.K, fitter.inputs.world_to_camera, idx)
        ids.append(render_face_ids(camera, verts, fitter.rig.faces))
    return BodyMaps(view, np.concatenate(ids), lm2d)


def parse_all(frames, masks, det: Detections, maps: BodyMaps, face_part: np.ndarray,
              progress: Progress, stage: str, seed: int = 0, votes: np.ndarray | None = None,
              models: P.ColourModels | None = None):
    """Label every frame. Returns labels (N, H, W) uint8, probs (N, H, W) float16, the
    models, and per frame the (H, W) bool head zone where hair counts as body."""
    size = masks.shape[1:]
    if models is None:
        seeds = [P.seed_masks(masks[i], maps.frame_parts(face_part, i, size),
                              det.face_box[i], float(det.face_score[i]),
                              det.landmarks[i][LM.MEDIAPIPE_INDEX],
                              det.visibility[i][LM.MEDIAPIPE_INDEX])
                 for i in range(len(frames))]
        skins, cloths, hairs = (list(m) for m in zip(*seeds))
        models = P.fit_colour_models(frames, skins, cloths, hairs, seed)
    labels = np.zeros(masks.shape, np.uint8)
    probs = np.zeros(masks.shape, np.float16)
    zones = []
    for i, rgb in enumerate(frames):
        progress.step(stage, i, len(frames))
        parts = maps.frame_parts(face_part, i, size)
        prior = P.prior_map(masks[i], parts)
        vote = None if votes is None else maps.frame_face_values(votes, i, size)
        zones.append(P.head_zone(parts, size))
        labels[i], probs[i] = P.parse_frame(rgb, masks[i], models, prior, vote, zones[-1])
    return labels, probs, models, zones


def parse_sequence(frames, masks, det: Detections, maps: BodyMaps, body, progress: Progress,
                   stage: str, seed: int = 0, temporal: bool = True):
    """Parse every frame; with `temporal`, a second pass with colour models re-fitted on
    the first pass's confident labels and the per-body-face vote as a prior.

    Returns labels (N, H, W) uint8 and P(cloth) (N, H, W) float16.
    """
    face_part = face_parts(body).numpy()
    labels, probs, models, zones = parse_all(frames, masks, det, maps, face_part, progress,
                                             stage, seed)
    if not temporal:
        return labels, probs
    models = P.refit_models(frames, labels, probs.astype(np.float32), zones, models,
                            seed) or models
    crops = maps.view.crop(labels, interpolation=cv2.INTER_NEAREST)
    votes = P.face_votes(list(maps.face_ids), list(crops), len(face_part))
    labels, probs, _, _ = parse_all(frames, masks, det, maps, face_part, progress, stage, seed,
                                    votes=votes, models=models)
    return labels, probs
