"""Arc length along a polyline."""

import numpy as np

from d3human_addon.core.geometry.polyline import arc_lengths


def test_arc_lengths_add_up_the_segments():
    points = np.array([[0, 0, 0], [3, 4, 0], [3, 4, 0], [3, 4, 2]])
    got = arc_lengths(points)
    assert got.dtype == np.float64 and got.tolist() == [0.0, 5.0, 5.0, 7.0]
    assert arc_lengths(points[:1]).tolist() == [0.0]
