"""Evenly spaced indices."""

import numpy as np

from d3human_addon.core.spacing import evenly_spaced


def test_evenly_spaced_keeps_both_ends_and_spreads_the_rest():
    got = evenly_spaced(100, 4)
    assert got.dtype == np.int64 and got.tolist() == [0, 33, 66, 99]
    assert evenly_spaced(10, 3).tolist() == [0, 4, 9]  # 4.5 rounds to even
    assert evenly_spaced(5, 12).tolist() == [0, 1, 2, 3, 4]  # fewer than asked for
    assert evenly_spaced(7, 1).tolist() == [0]
    for total, count in ((0, 3), (5, 0), (5, -1)):
        assert evenly_spaced(total, count).tolist() == []
    for total in range(1, 40):
        for count in range(1, total + 1):  # exactly `count` distinct indices
            got = evenly_spaced(total, count)
            assert len(got) == count and got[0] == 0
            assert got[-1] == (total - 1 if count > 1 else 0)
