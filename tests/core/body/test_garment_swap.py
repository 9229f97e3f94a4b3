"""Garment swap: correspondence through the body model, collision resolution."""

import numpy as np
import trimesh

from d3human_addon.core.body.garment_swap import (resolve_collisions, swap_garment,
                                                  transfer_through_body)
from d3human_addon.core.geometry.sdf import MeshSDF


def sphere(radius=0.3, subdivisions=3):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def test_same_body_is_the_identity_and_surface_points_follow_the_body():
    verts, faces = sphere()
    rng = np.random.default_rng(0)
    points = verts[rng.integers(0, len(verts), 50)] * 1.1 + rng.normal(scale=0.005,
                                                                       size=(50, 3))
    assert np.abs(transfer_through_body(points, verts, verts, faces) - points).max() < 1e-9
    # On the surface itself, points land where the body moved them (scaled and shifted).
    moved = verts * 1.5 + [0.1, 0.0, 0.2]
    on_surface = verts[faces[:20]].mean(axis=1)
    expected = on_surface * 1.5 + [0.1, 0.0, 0.2]
    assert np.abs(transfer_through_body(on_surface, verts, moved, faces) - expected).max() < 1e-9
    # Off the surface, the offset keeps its length along the new normal.
    off = on_surface * (1 + 0.02 / 0.3)
    got = transfer_through_body(off, verts, moved, faces)
    assert np.allclose(np.linalg.norm(got - expected, axis=1), 0.02, atol=2e-3)


def test_collisions_are_pushed_out_to_the_clearance():
    body_v, body_f = sphere(0.3)
    garment_v, garment_f = sphere(0.305, subdivisions=3)
    garment_v = garment_v + [0.02, 0, 0]  # one side sinks 1.5 cm into the body
    sdf = MeshSDF(body_v, body_f)
    assert sdf(garment_v).min() < -0.01
    fixed = resolve_collisions(garment_v, garment_f, sdf, clearance=0.005)
    assert sdf(fixed).min() > 0.005 - 1e-6
    # Vertices that were already clear stay (nearly) where they were.
    clear = sdf(garment_v) > 0.02
    assert np.abs(fixed[clear] - garment_v[clear]).max() < 0.01


def test_swap_garment_fits_a_larger_body_and_reskins():
    body_v, body_f = sphere(0.3)
    weights = np.stack([(body_v[:, 2] > 0), (body_v[:, 2] <= 0)], 1).astype(np.float64)
    garment_v, garment_f = sphere(0.31, subdivisions=3)
    keep = garment_f[(garment_v[garment_f][:, :, 2] > -0.1).all(axis=1)]  # open hem
    used, local = np.unique(keep, return_inverse=True)
    garment_v, garment_f = garment_v[used], local.reshape(-1, 3)
    big = body_v * 1.2
    swapped = swap_garment(garment_v, garment_f, body_v, big, body_f, big, body_f, weights)
    radius = np.linalg.norm(swapped.verts, axis=1)
    assert radius.min() > 0.36 + 0.005 - 1e-6  # outside B's body with the clearance
    assert np.abs(radius - 0.37).max() < 0.01  # the 1 cm ease is kept
    assert np.allclose(swapped.weights.sum(1), 1, atol=1e-5)
    top = swapped.verts[:, 2] > 0.2
    assert (swapped.weights[top, 0] > 0.9).all()
