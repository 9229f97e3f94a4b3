"""Clothing vs body inside the person mask, without a parsing network.

1. Colour models shared by all frames (mixtures in Lab, `colour_model`): skin seeded from
   the middle of the detected face box, hair from the rest of the fitted body's head,
   clothing from the fitted torso between the shoulders and the hips and from the pelvis
   just below the hips; re-fitted once on the confident labels of all frames.
2. Body is what is skin, or hair next to the head; clothing is the rest of the person:
   the clothing's colour density is its mixture or, where that is lower, a flat density
   (`OTHER_CLOTHING_LOG_DENSITY`), so a second garment of a colour the torso did not show
   (jeans under a long jacket) is still clothing unless it looks like skin. Per pixel,
   the clothing log-odds = that colour log-likelihood ratio + a prior from the fitted
   body's part under the pixel (head and hands are body, the torso is clothing, limbs are
   left to the colour; person pixels outside the body are loose clothing, less so next to
   the head) + an optional per-body-face prior (the temporal vote, below).
3. Spatial regularization: a few mean-field iterations whose neighbourhood term is a
   guided filter of the current labelling with the frame as the guide (an edge-aware
   dense CRF), then speckle removal.
4. Temporal consistency (`face_votes`): every frame's labels vote, through the fitted
   body's visible faces, on each body face being covered; the vote becomes the prior of a
   second pass, so a sleeve ends at the same place on the arm in every frame.
Limits (docs/prepare.md): clothing coloured like the skin, bare torsos, hats and gloves
are mislabelled; import SAM2 masks (`d3human import --kind masks`) to replace the parsing.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import landmarks as LM
from .body_render import PART
from .colour_model import MIN_VARIANCE, GaussianMixture, lab_features

LABEL_BODY, LABEL_CLOTH = 1, 2
PART_PRIOR = {PART["head"]: -5.0, PART["hand"]: -4.0, PART["torso"]: 2.5, PART["foot"]: -0.5}
OUTSIDE_BODY_PRIOR = 1.5        # person pixels the body does not cover: loose clothing
NEAR_HEAD_PRIOR = -1.0          # ... or hair within a head's width of the head (the colour decides)
# Log density (scaled Lab units, colour_model.lab_features) of "another garment": flat over
# the colours a garment can have (L/2 in 0..50, a and b in -100..100: 2e6 units^3), a
# priori 1 in 100 of the clothing. A skin component of 4-6 units' spread stays above it to
# about 4.5 standard deviations, so only colours near the skin's go to the skin. (1 in 1:
# a cream jacket's collar 96% clothing but the synthetic dress's clothing IoU 0.956; 1 in
# 100: 92% and 0.964; docs/prepare.md.)
OTHER_CLOTHING_LOG_DENSITY = -float(np.log(50.0 * 200.0 * 200.0)) - float(np.log(100.0))
# The skin seen on the face is lit one way; the same skin elsewhere on the body is in
# shade or in light, which moves its lightness most: the skin mixture's components keep at
# least this variance in L (scaled units^2: a standard deviation of 12 CIE L units).
SKIN_MIN_VARIANCE = np.array([36.0, 4.0, 4.0])
VOTE_WEIGHT = 1.5
COLOUR_CLIP = 8.0
MEAN_FIELD_ITERATIONS = 3
MEAN_FIELD_WEIGHT = 4.0
MIN_SEED_PIXELS = 30            # fewer seed pixels than this fit no colour model
CONFIDENT = 0.25                # |P(cloth) - 0.5| above this counts as a clear decision


@dataclass
class ColourModels:
    skin: GaussianMixture
    cloth: GaussianMixture
    hair: GaussianMixture | None = None

    def log_odds(self, lab: np.ndarray, near_head: np.ndarray | None = None) -> np.ndarray:
        """(P, 3) Lab features -> (P,) clipped log P(c | cloth) - log P(c | body).

        Body is skin, or hair where `near_head` ((P,) bool; None: nowhere); clothing is
        its mixture or any other colour (OTHER_CLOTHING_LOG_DENSITY), whichever is likelier.
        """
        body = self.skin.log_likelihood(lab)
        if self.hair is not None and near_head is not None and near_head.any():
            body[near_head] = np.logaddexp(body[near_head],
                                           self.hair.log_likelihood(lab[near_head]))
        cloth = np.maximum(self.cloth.log_likelihood(lab), OTHER_CLOTHING_LOG_DENSITY)
        return np.clip(cloth - body, -COLOUR_CLIP, COLOUR_CLIP)


def _erode(mask: np.ndarray, radius: int) -> np.ndarray:
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.erode(mask.astype(np.uint8), k) > 0


def _quad_mask(quad: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    out = np.zeros(shape, np.uint8)
    cv2.fillConvexPoly(out, np.round(quad).astype(np.int32), 1)
    return out > 0


def _lerp(t, a, b):
    return a + t * (b - a)


def torso_band(landmarks: np.ndarray, shape: tuple[int, int], top: float = 0.4,
               bottom: float = 0.9, inset: float = 0.2) -> np.ndarray:
    """(H, W) bool quadrilateral between the shoulders and the hips (fractions along)."""
    i = LM.index
    ls, rs = landmarks[i("left_shoulder")], landmarks[i("right_shoulder")]
    lh, rh = landmarks[i("left_hip")], landmarks[i("right_hip")]
    l_top, r_top = _lerp(top, ls, lh), _lerp(top, rs, rh)
    l_bot, r_bot = _lerp(bottom, ls, lh), _lerp(bottom, rs, rh)
    return _quad_mask(np.array([_lerp(inset, l_top, r_top), _lerp(1 - inset, l_top, r_top),
                                _lerp(1 - inset, l_bot, r_bot), _lerp(inset, l_bot, r_bot)]),
                      shape)


def hip_band(landmarks: np.ndarray, shape: tuple[int, int], depth: float = 0.2) -> np.ndarray:
    """(H, W) bool band from the hips to `depth` of the way to the knees: the pelvis, which
    every lower garment (briefs, shorts, trousers, skirts) covers."""
    i = LM.index
    lh, rh = landmarks[i("left_hip")], landmarks[i("right_hip")]
    lk, rk = landmarks[i("left_knee")], landmarks[i("right_knee")]
    return _quad_mask(np.array([lh, rh, _lerp(depth, rh, rk), _lerp(depth, lh, lk)]), shape)


def _box_mask(box: np.ndarray, scale: float, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: the middle `scale` of an (x0, y0, x1, y1) box."""
    h, w = shape
    x0, y0, x1, y1 = box
    cx, cy, hw, hh = (x0 + x1) / 2, (y0 + y1) / 2, scale / 2 * (x1 - x0), scale / 2 * (y1 - y0)
    out = np.zeros(shape, bool)
    out[int(max(0, cy - hh)):int(min(h, cy + hh + 1)),
        int(max(0, cx - hw)):int(min(w, cx + hw + 1))] = True
    return out


def seed_masks(person: np.ndarray, parts: np.ndarray | None, face_box: np.ndarray,
               face_score: float, landmarks: np.ndarray, confidence: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Skin, clothing and hair seed pixels of one frame: three (H, W) bool.

    Skin is the middle of the face box; hair is the fitted head outside it (all of the
    head without a face), which may be bare skin too: both are body."""
    h, w = person.shape
    size = max(4, int(np.sqrt(person.sum()) * 0.03))
    core = _erode(person, max(1, size // 2))
    head = (np.zeros((h, w), bool) if parts is None
            else _erode(parts == PART["head"], max(1, size // 2)))
    if face_score > 0.5 and np.all(np.isfinite(face_box)):
        skin, hair = _box_mask(face_box, 0.6, (h, w)), head & ~_box_mask(face_box, 1.2, (h, w))
    else:
        skin, hair = np.zeros((h, w), bool), head
    cloth = np.zeros((h, w), bool)
    torso_ids = [LM.index(n) for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip")]
    if confidence[torso_ids].min() > 0.5:
        cloth = torso_band(landmarks, (h, w))
        if parts is not None:
            cloth &= _erode(parts == PART["torso"], 1)
    legs = [LM.index(n) for n in ("left_hip", "right_hip", "left_knee", "right_knee")]
    if confidence[legs].min() > 0.5:
        pelvis = hip_band(landmarks, (h, w))
        if parts is not None:
            pelvis &= _erode(parts > 0, 1)
        cloth |= pelvis
    cloth &= core & ~skin & ~hair
    return skin & core, cloth, hair & core


def _pooled(images, masks) -> np.ndarray:
    px = [lab_features(im[m]) for im, m in zip(images, masks) if m.any()]
    return np.concatenate(px) if px else np.zeros((0, 3), np.float32)


# Per model: mixture components, seed offset and variance floor.
MIXTURES = {"skin": (4, 0, SKIN_MIN_VARIANCE), "cloth": (6, 1, MIN_VARIANCE),
            "hair": (4, 2, MIN_VARIANCE)}


def _mixture(kind: str, px: np.ndarray, seed: int) -> GaussianMixture | None:
    """The `kind` model fitted to (S, 3) Lab pixels; None with fewer than MIN_SEED_PIXELS."""
    components, offset, floor = MIXTURES[kind]
    if len(px) < MIN_SEED_PIXELS:
        return None
    return GaussianMixture.fit(px, components, seed=seed + offset, min_variance=floor)


def fit_colour_models(images, skins, cloths, hairs=None, seed: int = 0) -> ColourModels | None:
    """Mixtures from seed pixels pooled over frames; None without enough clothing or body
    seeds. No face in any frame: the head's colours stand for the skin's too."""
    skin, cloth = _pooled(images, skins), _pooled(images, cloths)
    hair = _pooled(images, hairs) if hairs is not None else np.zeros((0, 3), np.float32)
    if len(skin) < MIN_SEED_PIXELS:
        skin = hair
    if len(skin) < MIN_SEED_PIXELS or len(cloth) < MIN_SEED_PIXELS:
        return None
    return ColourModels(_mixture("skin", skin, seed), _mixture("cloth", cloth, seed),
                        _mixture("hair", hair, seed))


def head_zone(parts: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: the fitted head grown by about its width, where hair may be."""
    if parts is None:
        return np.zeros(shape, bool)
    head = (parts == PART["head"]).astype(np.uint8)
    if not head.any():
        return head > 0
    radius = max(2, int(np.sqrt(head.sum()) * 0.6))
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(head, k) > 0


def prior_map(person: np.ndarray, parts: np.ndarray | None) -> np.ndarray:
    """(H, W) float32 clothing log-odds from the fitted body's part layout."""
    prior = np.zeros(person.shape, np.float32)
    if parts is None:
        return prior
    for part, value in PART_PRIOR.items():
        prior[parts == part] = value
    outside = person & (parts == 0)
    prior[outside] = OUTSIDE_BODY_PRIOR
    prior[outside & head_zone(parts, person.shape)] = NEAR_HEAD_PRIOR
    return prior


def parse_frame(rgb: np.ndarray, person: np.ndarray, models: ColourModels | None,
                prior: np.ndarray, vote: np.ndarray | None = None,
                near_head: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Label one frame.

    Args:
        rgb: (H, W, 3) uint8; person: (H, W) bool; prior: (H, W) float32 log-odds;
        vote: optional (H, W) float32 log-odds of the temporal vote (0 = no opinion);
        near_head: optional (H, W) bool where hair counts as body (`head_zone`).
    Returns:
        labels (H, W) uint8 in {0, 1, 2} and P(cloth) (H, W) float32 (0 outside).
    """
    h, w = person.shape
    labels = np.zeros((h, w), np.uint8)
    prob = np.zeros((h, w), np.float32)
    if not person.any():
        return labels, prob
    ys, xs = np.nonzero(person)
    pad = 4
    y0, y1 = max(0, ys.min() - pad), min(h, ys.max() + pad + 1)
    x0, x1 = max(0, xs.min() - pad), min(w, xs.max() + pad + 1)
    inside = person[y0:y1, x0:x1]
    unary = prior[y0:y1, x0:x1].copy()
    if vote is not None:
        unary += VOTE_WEIGHT * vote[y0:y1, x0:x1]
    if models is not None:
        crop = rgb[y0:y1, x0:x1]
        zone = None if near_head is None else near_head[y0:y1, x0:x1][inside]
        unary[inside] += models.log_odds(lab_features(crop[inside]), zone)
    guide = np.ascontiguousarray(rgb[y0:y1, x0:x1])
    radius = max(1, int(round(0.012 * max(y1 - y0, x1 - x0))))
    q = _sigmoid(unary)
    for _ in range(MEAN_FIELD_ITERATIONS):
        # Neighbourhood agreement: edge-aware average of (2q - 1) over the person only.
        num = cv2.ximgproc.guidedFilter(guide, ((2 * q - 1) * inside).astype(np.float32),
                                        radius, 600.0)
        den = cv2.ximgproc.guidedFilter(guide, inside.astype(np.float32), radius, 600.0)
        agree = num / np.maximum(den, 1e-3)
        q = _sigmoid(unary + MEAN_FIELD_WEIGHT * agree)
    cloth = (q > 0.5) & inside
    cloth = _despeckle(cloth, inside)
    out = np.where(cloth, LABEL_CLOTH, LABEL_BODY).astype(np.uint8) * inside
    labels[y0:y1, x0:x1] = out
    prob[y0:y1, x0:x1] = q * inside
    return labels, prob


def _despeckle(cloth: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Flip connected regions of either label smaller than 0.3% of the person."""
    limit = max(4, int(0.003 * inside.sum()))
    out = cloth.copy()
    for value in (True, False):
        region = ((out == value) & inside).astype(np.uint8)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(region, 8)
        small = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] < limit) + 1
        out[np.isin(labels, small)] = not value
    return out


def coverage(prob: np.ndarray, person: np.ndarray) -> float:
    """Fraction of person pixels decided with a clear margin (|P(cloth) - 0.5| > CONFIDENT)."""
    n = int(person.sum())
    if n == 0:
        return 0.0
    return float((np.abs(prob[person] - 0.5) > CONFIDENT).sum() / n)


def face_votes(face_ids: list[np.ndarray], labels_crop: list[np.ndarray],
               num_faces: int) -> np.ndarray:
    """Per-body-face clothing log-odds from every frame's labels.

    Args:
        face_ids: per frame (h, w) int64 visible body face (-1 none), crop resolution.
        labels_crop: per frame (h, w) uint8 labels at the same resolution.
    Returns:
        (F,) float32 log((n_cloth + 1) / (n_body + 1)), 0 for faces never seen.
    """
    cloth = np.zeros(num_faces)
    body = np.zeros(num_faces)
    for ids, lab in zip(face_ids, labels_crop):
        seen = (ids >= 0) & (lab > 0)
        cloth += np.bincount(ids[seen], weights=(lab[seen] == LABEL_CLOTH), minlength=num_faces)
        body += np.bincount(ids[seen], weights=(lab[seen] == LABEL_BODY), minlength=num_faces)
    return np.log((cloth + 1.0) / (body + 1.0)).astype(np.float32)


def refit_models(images, labels, probs, near_heads, models: ColourModels | None,
                 seed: int = 0) -> ColourModels | None:
    """Colour models from every frame's confident labels (the EM-style second round):
    skin from body pixels away from the head, hair from those next to it (`near_heads`:
    per frame (H, W) bool), clothing from clothing pixels. A model with too few pixels
    stays as it was in `models` (a clothed person may show no skin below the head)."""
    body = [(lab == LABEL_BODY) & (p < 0.5 - CONFIDENT) for lab, p in zip(labels, probs)]
    cloths = [(lab == LABEL_CLOTH) & (p > 0.5 + CONFIDENT) for lab, p in zip(labels, probs)]
    skins = [b & ~z for b, z in zip(body, near_heads)]
    hairs = [b & z for b, z in zip(body, near_heads)]
    if models is None:
        return fit_colour_models(images, skins, cloths, hairs, seed)
    return ColourModels(*(_mixture(kind, _pooled(images, masks), seed) or getattr(models, kind)
                          for kind, masks in (("skin", skins), ("cloth", cloths),
                                              ("hair", hairs))))


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return (0.5 * (1.0 + np.tanh(0.5 * x))).astype(np.float32)
