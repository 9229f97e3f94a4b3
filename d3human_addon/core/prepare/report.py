"""The per-frame quality report (`prepare_report.json`) and its flags.

Per frame: landmark confidence (mean MediaPipe visibility of the 12 limb landmarks), 2D
reprojection error of the fitted body's landmarks (pixels and over the person's height),
silhouette IoU of the fitted body against the person mask (the body is inside the
clothes, so loose garments lower it: compare frames with each other, not with 1), parsing
coverage (person pixels whose label was decided with a clear margin) and the share of the
person cut off by the image border.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from .settings import QualityThresholds

REPORT_NAME = "prepare_report.json"
REPORT_FORMAT = "d3human-prepare-report"


@dataclass
class FrameQuality:
    """Quality numbers of one frame (source frame index = where it came from)."""

    source_frame: int
    detected: bool
    landmark_confidence: float = 0.0
    reprojection_error_px: float = float("nan")
    reprojection_error: float = float("nan")
    silhouette_iou: float = 0.0
    parsing_coverage: float = 0.0
    border_fraction: float = 0.0
    flags: list[str] = field(default_factory=list)
    frame: int | None = None          # index in the written sequence (None when dropped)

    def to_json(self) -> dict:
        out = asdict(self)
        for key, value in out.items():
            if isinstance(value, float):
                out[key] = None if not np.isfinite(value) else round(value, 5)
        return out


def flag(q: FrameQuality, t: QualityThresholds) -> list[str]:
    """The reasons frame `q` is unreliable (empty when it is fine)."""
    if not q.detected:
        return ["no person detected"]
    flags = []
    if q.border_fraction > t.max_border_fraction:
        flags.append("person cut off by the image border")
    if q.landmark_confidence < t.min_landmark_confidence:
        flags.append(f"low landmark confidence ({q.landmark_confidence:.2f})")
    if not q.reprojection_error <= t.max_reprojection_error:
        flags.append(f"high reprojection error ({q.reprojection_error:.3f} of the height)")
    if q.silhouette_iou < t.min_silhouette_iou:
        flags.append(f"low silhouette IoU of the fitted body ({q.silhouette_iou:.2f})")
    if q.parsing_coverage < t.min_parsing_coverage:
        flags.append(f"uncertain clothing/body parsing ({q.parsing_coverage:.2f})")
    return flags


def border_fraction(person: np.ndarray, height: float) -> float:
    """Person pixels on the outermost image rows/columns, over the person's height."""
    if height <= 0:
        return 0.0
    edge = int(person[0].sum() + person[-1].sum() + person[1:-1, 0].sum() + person[1:-1, -1].sum())
    return edge / float(height)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


def frame_ranges(indices: list[int]) -> str:
    """[3, 4, 5, 9] -> '3-5, 9'."""
    if not indices:
        return ""
    parts, start, prev = [], indices[0], indices[0]
    for i in list(indices[1:]) + [None]:
        if i is not None and i == prev + 1:
            prev = i
            continue
        parts.append(f"{start}-{prev}" if prev > start else f"{start}")
        if i is not None:
            start = prev = i
    return ", ".join(parts)


def build_report(frames: list[FrameQuality], thresholds: QualityThresholds, **info) -> dict:
    """The JSON object of prepare_report.json."""
    flagged = [q.source_frame for q in frames if q.flags]
    dropped = [q.source_frame for q in frames if q.frame is None]
    summary = {
        "frames_in": len(frames), "frames_out": len(frames) - len(dropped),
        "flagged_source_frames": flagged, "dropped_source_frames": dropped,
    }
    kept = [q for q in frames if q.detected]
    for key in ("landmark_confidence", "reprojection_error_px", "silhouette_iou",
                "parsing_coverage"):
        values = [getattr(q, key) for q in kept if np.isfinite(getattr(q, key))]
        summary[f"mean_{key}"] = round(float(np.mean(values)), 5) if values else None
    return {"format": REPORT_FORMAT, "version": 1, "summary": summary,
            "thresholds": asdict(thresholds), **info,
            "frames": [q.to_json() for q in frames]}
