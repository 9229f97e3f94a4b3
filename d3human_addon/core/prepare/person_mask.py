"""The person silhouette: MediaPipe's soft segmentation with its edge moved to the colours.

MediaPipe's pose segmentation is computed on a ~256 px crop and is soft and slightly
displaced at the edges. Near its edge, each pixel is unmixed into the nearby person and
background colours (`refine_person_mask`); the share of the person decides. Small people
(under MIN_REFINE_HEIGHT pixels) keep MediaPipe's edge.
"""

from __future__ import annotations

import cv2
import numpy as np


BAND_FRACTION = 0.01   # half-width of the undecided band, fraction of the person's size
PRIOR_WEIGHT = 2.0     # weight of MediaPipe's log-odds against the colour evidence
ALPHA_GAIN = 12.0      # log-odds per unit of alpha away from 1/2
MIN_CONTRAST = 12.0    # |F - B| (RGB levels) below which colour says nothing
MIN_SAMPLES = 30
SAMPLE_INSET = 1       # person colour samples this many pixels inside MediaPipe's edge
BG_INSET = 4           # background samples this far outside (blurred edges reach ~2 px)
MIN_REFINE_HEIGHT = 180  # pixels: smaller people keep MediaPipe's edge (too few pixels for
                         # local colours; measured worse at 150 px, better from 200 px up)
SAMPLE_SIGMA = 2.0     # pixels, radius of the local colour averages
ALPHA_SMOOTH = 0.7      # pixels: alpha is averaged over about a pixel (compression noise)


def _disk(radius: int) -> np.ndarray:
    r = max(1, int(radius))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def person_box(prob: np.ndarray, landmarks: np.ndarray | None, margin: float = 0.15
               ) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1) exclusive pixel box around the person, with a margin; None if empty.

    Args:
        prob: (H, W) float32 person probability in [0, 1].
        landmarks: optional (L, 2) float32 pixels of confidently visible landmarks.
    """
    h, w = prob.shape
    ys, xs = np.nonzero(prob > 0.1)
    pts_x, pts_y = list(xs), list(ys)
    if landmarks is not None and len(landmarks):
        pts_x += list(landmarks[:, 0])
        pts_y += list(landmarks[:, 1])
    if not pts_x:
        return None
    x0, x1, y0, y1 = min(pts_x), max(pts_x), min(pts_y), max(pts_y)
    pad = margin * max(x1 - x0, y1 - y0) + 4
    return (int(max(0, x0 - pad)), int(max(0, y0 - pad)),
            int(min(w, x1 + pad + 1)), int(min(h, y1 + pad + 1)))


def refine_person_mask(rgb: np.ndarray, prob: np.ndarray,
                       landmarks: np.ndarray | None = None) -> np.ndarray:
    """Move MediaPipe's person edge to where the frame's colours change.

    Pixels well inside / outside MediaPipe's silhouette (beyond a band of about 2% of the
    person's size) are kept. In the band, each pixel's colour c is explained as a blend
    of the nearby person colour F and background colour B (local averages of the kept
    pixels on either side): alpha = (c - B).(F - B) / |F - B|^2, the share of the pixel
    the person covers. A pixel is person when alpha > 1/2, which is unbiased on the
    blurred edges of real (and compressed) video, unlike a colour classifier that favours
    the more varied side; MediaPipe's log-odds decide where F and B look alike.

    Args:
        rgb: (H, W, 3) uint8 RGB frame.
        prob: (H, W) float32 person probability in [0, 1] (MediaPipe).
        landmarks: optional (L, 2) float32 pixels of confidently visible landmarks (they
            widen the working box when MediaPipe's mask misses a hand or a foot).
    Returns:
        (H, W) bool person mask.
    """
    h, w = prob.shape
    box = person_box(prob, landmarks)
    if box is None:
        return np.zeros((h, w), bool)
    x0, y0, x1, y1 = box
    p = prob[y0:y1, x0:x1].astype(np.float32)
    inside = p > 0.5
    rows = np.flatnonzero(inside.any(axis=1))
    if len(rows) == 0 or rows[-1] - rows[0] + 1 < MIN_REFINE_HEIGHT:
        out = np.zeros((h, w), bool)
        out[y0:y1, x0:x1] = _clean(inside) if inside.any() else inside
        return out
    size = max(x1 - x0, y1 - y0)
    band = max(2, round(BAND_FRACTION * size))
    core_in = cv2.erode(inside.astype(np.uint8), _disk(band)) > 0
    core_out = cv2.dilate(inside.astype(np.uint8), _disk(band)) == 0
    undecided = ~(core_in | core_out)
    out = np.zeros((h, w), bool)
    if core_in.sum() < MIN_SAMPLES or core_out.sum() < MIN_SAMPLES or not undecided.any():
        out[y0:y1, x0:x1] = inside
        return out
    img = rgb[y0:y1, x0:x1].astype(np.float32)
    # Colour samples close to the edge (thin arms have no pixel a band inside the edge).
    near_in = cv2.erode(inside.astype(np.uint8), _disk(SAMPLE_INSET)) > 0
    near_out = cv2.dilate(inside.astype(np.uint8), _disk(BG_INSET)) == 0
    fg = _local_mean(img, near_in | core_in, SAMPLE_SIGMA)
    bg = _local_mean(img, near_out | core_out, SAMPLE_SIGMA)
    d = fg - bg
    d2 = (d * d).sum(-1)
    alpha = ((img - bg) * d).sum(-1) / np.maximum(d2, 1e-6)
    if ALPHA_SMOOTH > 0:
        alpha = cv2.GaussianBlur(alpha, (0, 0), ALPHA_SMOOTH)
    contrast = np.clip((np.sqrt(d2) - MIN_CONTRAST) / MIN_CONTRAST, 0.0, 1.0)
    q = np.clip(p, 1e-3, 1 - 1e-3)
    score = (contrast * ALPHA_GAIN * (np.clip(alpha, -0.5, 1.5) - 0.5)
             + PRIOR_WEIGHT * np.log(q / (1 - q)))
    score[core_in] = 20.0
    score[core_out] = -20.0
    out[y0:y1, x0:x1] = _clean(score > 0)
    return out


def _local_mean(img: np.ndarray, mask: np.ndarray, sigma: float) -> np.ndarray:
    """Normalized convolution: Gaussian average of img over `mask` pixels (H, W, 3)."""
    m = mask.astype(np.float32)
    k = int(2 * round(2.5 * sigma) + 1)
    num = cv2.GaussianBlur(img * m[..., None], (k, k), sigma)
    den = cv2.GaussianBlur(m, (k, k), sigma)
    # Pixels far from any kept pixel: widen the search once.
    far = den < 1e-3
    if far.any():
        k2 = 4 * k + 1
        num2 = cv2.GaussianBlur(img * m[..., None], (k2, k2), 4 * sigma)
        den2 = cv2.GaussianBlur(m, (k2, k2), 4 * sigma)
        num[far], den[far] = num2[far], den2[far]
    return num / np.maximum(den, 1e-6)[..., None]


def _clean(mask: np.ndarray) -> np.ndarray:
    """Keep the largest connected component and those at least 2% of its size; fill holes
    smaller than 0.5% of the person (GrabCut speckle)."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), 8)
    if count <= 1:
        return mask
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.flatnonzero(areas >= 0.02 * areas.max()) + 1
    out = np.isin(labels, keep)
    holes = ~out
    count, labels, stats, _ = cv2.connectedComponentsWithStats(holes.astype(np.uint8), 4)
    small = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] < 0.005 * out.sum()) + 1
    # Holes touching the crop border are background, never filled.
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    small = np.setdiff1d(small, border)
    out[np.isin(labels, small)] = True
    return out
