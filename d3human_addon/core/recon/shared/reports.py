"""What a stage reports about its run: the final losses (mean of the last steps), PNG
previews: line plots of losses and per-frame errors, label overlays on the input frames."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from ...io.layout import write_rgb_png

COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
          (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
# Overlay colours (RGB) of the label previews.
CLOTH_RGB = np.array([150, 90, 220], np.float32)
BODY_RGB = np.array([240, 170, 90], np.float32)


class LossHistory:
    """A stage's losses at every step, one row of `names` per step; a term the step did not
    compute is NaN, so it is left out of the final losses (not reported as 0)."""

    def __init__(self, names: tuple[str, ...]):
        self.names = names
        self.rows: list[list[float]] = []

    def append(self, losses: dict[str, float]) -> None:
        self.rows.append([losses.get(k, float("nan")) for k in self.names])

    def final(self, last: int = 20) -> dict[str, float]:
        """Each loss's mean over the last `last` steps (per-step values are noisy)."""
        if not self.rows:
            return {}
        means = np.asarray(self.rows[-last:], dtype=np.float64).mean(0)
        return {k: float(v) for k, v in zip(self.names, means) if math.isfinite(v)}

    def state(self) -> "torch.Tensor":
        """(steps, names) float64, for a checkpoint."""
        import torch

        return torch.tensor(self.rows, dtype=torch.float64).reshape(-1, len(self.names))

    def load(self, state) -> None:
        self.rows = state.tolist()


def stage_timings(phases: dict[str, float], steps: int) -> dict:
    """result.json's timings of a stage: its phases (seconds, `optimize_s` among them) with
    total_s, steps and s_per_step added."""
    return dict(phases, total_s=sum(phases.values()), steps=steps,
                s_per_step=phases["optimize_s"] / max(steps, 1))


def overlay_labels(image: np.ndarray, cloth_mask: np.ndarray, body_mask: np.ndarray
                   ) -> np.ndarray:
    """(H, W, 3) uint8 `image` tinted where the (H, W) bool masks are set."""
    out = image.astype(np.float32)
    for mask, rgb in ((body_mask, BODY_RGB), (cloth_mask, CLOTH_RGB)):
        out[mask] = 0.45 * out[mask] + 0.55 * rgb
    return np.clip(out, 0, 255).astype(np.uint8)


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
    # Terms a run does not use are NaN (or 0) throughout: they get no line and no label.
    finite = [y[np.isfinite(y)] for y in clean.values()]
    top = max([f.max() for f in finite if f.size] + [1e-9])
    row = -1
    for name, y in clean.items():
        ok = np.isfinite(y) & ((y > 0) if log else True)
        if ok.sum() < 2:
            continue
        row += 1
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


def write_loss_curves(result_dir: Path, name: str, losses: LossHistory,
                      title: str) -> list[Path]:
    """previews/<name>.png of a stage's per-step losses, log scale, each to its own range (a
    picture of convergence, not of magnitudes); nothing without steps."""
    if not losses.rows:
        return []
    data = np.asarray(losses.rows, np.float64)
    path = result_dir / "previews" / f"{name}.png"
    write_rgb_png(path, plot_series({k: data[:, j].tolist() for j, k in enumerate(losses.names)},
                                title, log=True))
    return [path]
