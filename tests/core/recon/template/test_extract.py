"""Extraction helpers."""

import numpy as np

from d3human_addon.core.recon.template.extract import grow_faces


def strip(n):
    """A strip of 2n triangles, face k next to faces k - 1 and k + 1."""
    faces = []
    for i in range(n):
        a, b, c, d = 2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3
        faces += [[a, b, c], [b, d, c]]
    return np.array(faces)


def test_grow_faces_reaches_rings_of_edge_neighbours():
    faces = strip(10)
    chosen = np.zeros(len(faces), bool)
    chosen[10] = True
    assert np.flatnonzero(grow_faces(faces, chosen, 0)).tolist() == [10]
    assert np.flatnonzero(grow_faces(faces, chosen, 1)).tolist() == [9, 10, 11]
    assert np.flatnonzero(grow_faces(faces, chosen, 3)).tolist() == list(range(7, 14))
    assert not grow_faces(faces, np.zeros(len(faces), bool), 3).any()
