"""Pins and piece selection of `--dynamics sim` (core/synth/dynamics.py; no bpy needed).

The simulation itself runs in Blender: tests/blender/test_synth_dynamics.py.
"""

from types import SimpleNamespace

import numpy as np
import pytest

from d3human_addon.core.errors import InputError
from d3human_addon.core.synth.dynamics import (ClothSolver, build_sim_spec, pin_weights,
                                               top_loop_distance)
from d3human_addon.core.synth.registry import GARMENTS, PinSpec


def tube(rings=21, segments=64, radius=0.2, top=1.0, spacing=0.01):
    """An open cylinder about Z, rings every `spacing` m downwards from `top`."""
    angles = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    z = top - spacing * np.arange(rings)
    verts = np.stack([np.tile(radius * np.cos(angles), rings),
                      np.tile(radius * np.sin(angles), rings), np.repeat(z, segments)], 1)
    r, s = np.meshgrid(np.arange(rings - 1), np.arange(segments), indexing="ij")
    a, b = r * segments + s, r * segments + (s + 1) % segments
    faces = np.concatenate([np.stack([a, a + segments, b + segments], -1).reshape(-1, 3),
                            np.stack([a, b + segments, b], -1).reshape(-1, 3)])
    return verts, faces


def test_distance_runs_down_from_the_top_loop():
    verts, faces = tube()
    distance = top_loop_distance(verts, faces)
    drop = 1.0 - verts[:, 2]
    # Along the edge graph: straight down the vertical edges, never shorter than the drop.
    np.testing.assert_allclose(distance, drop, atol=1e-12)
    flipped = verts * [1, 1, -1]
    assert top_loop_distance(flipped, faces).max() == pytest.approx(0.2)
    assert np.allclose(top_loop_distance(flipped, faces)[verts[:, 2] == verts[:, 2].min()], 0)


def test_pin_weights_hold_the_top_and_free_the_rest():
    verts, faces = tube(rings=41)
    weights = pin_weights(top_loop_distance(verts, faces), PinSpec(depth=0.1, falloff=0.2))
    drop = 1.0 - verts[:, 2]
    assert np.all(weights[drop <= 0.1 + 1e-9] == 1.0)
    assert np.all(weights[drop >= 0.3 - 1e-9] == 0.0)
    between = (drop > 0.1) & (drop < 0.3)
    order = np.argsort(drop[between])
    assert np.all(np.diff(weights[between][order]) <= 0) and weights[between].min() > 0


def test_a_closed_piece_has_nothing_to_hang_from():
    tetrahedron = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]])
    with pytest.raises(InputError, match="open boundary"):
        top_loop_distance(np.eye(4, 3), tetrahedron)


def test_only_pieces_with_a_pin_are_simulated():
    loose = [(g.name, p.name) for g in GARMENTS.values() for p in g.pieces if p.pin is not None]
    assert ("dress", "dress") in loose and ("tank-skirt", "skirt") in loose
    assert ("tank-skirt", "tank") not in loose
    assert all(p.cloth_kind in ("skirt", "dress")
               for g in GARMENTS.values() for p in g.pieces if p.pin is not None)
    data = SimpleNamespace(config=SimpleNamespace(garment="tshirt-shorts"),
                           stats={"pieces": [{"vertices": 3}, {"vertices": 3}]})
    assert build_sim_spec(data, np.zeros((0, 3), np.int64), ClothSolver()) is None
    assert ClothSolver().collision_distance == pytest.approx(0.006)
