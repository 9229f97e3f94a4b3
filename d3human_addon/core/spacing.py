"""Evenly spaced indices: the frames a bake, a preview or a check reads out of a clip, the
bones of a chain a shorter chain keeps. Numpy only."""

from __future__ import annotations

import numpy as np


def evenly_spaced(total: int, count: int) -> np.ndarray:
    """(k,) int64 increasing indices into range(total), k = min(count, total): the first,
    the last (for k > 1) and the others evenly between, rounded to the nearest; empty
    when `total` or `count` is not positive."""
    if total <= 0 or count <= 0:
        return np.zeros(0, np.int64)
    return np.unique(np.linspace(0, total - 1, min(count, total)).round().astype(np.int64))
