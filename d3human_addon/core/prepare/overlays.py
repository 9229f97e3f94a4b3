"""Preview images (`previews/`): labels, fitted body and landmarks over the frames.

Each `previews/NNNNNN.png` has two panels side by side: left, the frame tinted by the
labels (clothing orange, body blue) with the person outline; right, the fitted body's
parts over the dimmed frame, its outline, MediaPipe's landmarks (red) and the fitted
body's landmarks (yellow). `previews/contact_sheet.png` tiles up to 16 frames' left panels.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..io.layout import frame_name, write_png

LABEL_COLOURS = np.array([[0, 0, 0], [60, 120, 255], [255, 150, 40]], np.float32)  # RGB
PART_COLOURS = np.array([[0, 0, 0], [230, 80, 80], [80, 200, 120], [240, 200, 60],
                         [200, 120, 240], [255, 120, 200], [60, 180, 220], [120, 120, 255],
                         [250, 250, 250]], np.float32)


def _outline(rgb: np.ndarray, mask: np.ndarray, colour) -> None:
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(rgb, contours, -1, colour, 1)


def preview_frame(rgb: np.ndarray, labels: np.ndarray, parts: np.ndarray,
                  landmarks: np.ndarray, confidence: np.ndarray,
                  fitted: np.ndarray) -> np.ndarray:
    """One two-panel preview (H, 2W, 3) uint8 RGB.

    Args:
        rgb: (H, W, 3) uint8; labels: (H, W) uint8 0/1/2; parts: (H, W) int part ids of the
        fitted body (0 = none); landmarks: (L, 2) px MediaPipe, confidence (L,);
        fitted: (L, 2) px, the fitted body's landmarks.
    """
    img = rgb.astype(np.float32)
    tint = LABEL_COLOURS[np.clip(labels, 0, 2)]
    left = np.where(labels[..., None] > 0, 0.45 * img + 0.55 * tint, 0.6 * img).astype(np.uint8)
    _outline(left, labels > 0, (255, 255, 255))
    body = parts > 0
    colour = PART_COLOURS[np.clip(parts, 0, len(PART_COLOURS) - 1)]
    right = np.where(body[..., None], 0.35 * img + 0.65 * colour, 0.5 * img).astype(np.uint8)
    _outline(right, body, (40, 255, 40))
    radius = max(1, round(min(rgb.shape[:2]) / 200))
    for (x, y), c in zip(landmarks, confidence):
        if c > 0.3 and np.isfinite(x) and np.isfinite(y):
            cv2.circle(right, (int(round(x)), int(round(y))), radius + 1, (255, 40, 40), -1)
    for x, y in fitted:
        if np.isfinite(x) and np.isfinite(y) and abs(x) < 1e5 and abs(y) < 1e5:
            cv2.circle(right, (int(round(x)), int(round(y))), radius, (255, 240, 0), -1)
    return np.concatenate([left, right], axis=1)


def write_previews(folder: Path, previews: dict[int, np.ndarray]) -> None:
    """previews/NNNNNN.png (RGB panels keyed by frame) and a contact sheet of up to 16."""
    folder.mkdir(parents=True, exist_ok=True)
    for index, image in previews.items():
        write_png(folder / frame_name(index), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if not previews:
        return
    keys = sorted(previews)
    pick = [keys[i] for i in np.linspace(0, len(keys) - 1, min(16, len(keys))).round().astype(int)]
    tiles = [previews[k][:, :previews[k].shape[1] // 2] for k in dict.fromkeys(pick)]
    h, w = tiles[0].shape[:2]
    scale = min(1.0, 256.0 / max(h, w))
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    tiles = [cv2.resize(t, size, interpolation=cv2.INTER_AREA) for t in tiles]
    cols = min(4, len(tiles))
    rows = -(-len(tiles) // cols)
    sheet = np.zeros((rows * size[1], cols * size[0], 3), np.uint8)
    for k, tile in enumerate(tiles):
        r, c = divmod(k, cols)
        sheet[r * size[1]:(r + 1) * size[1], c * size[0]:(c + 1) * size[0]] = tile
    write_png(folder / "contact_sheet.png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
