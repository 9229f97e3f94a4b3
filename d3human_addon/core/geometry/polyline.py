"""Lengths along a polyline. Numpy only."""

from __future__ import annotations

import numpy as np


def arc_lengths(points) -> np.ndarray:
    """(n,) float64 distance along the polyline `points` (n, D) from its first point to
    each of its points (0 first, the polyline's length last)."""
    points = np.asarray(points, np.float64)
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])
