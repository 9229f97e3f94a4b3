"""Skin-weight transfer from the anny body onto its own surface and onto a loose skirt."""

import time

import numpy as np
import pytest
import torch

from d3human_addon.core.body.skin_transfer import transfer_skin_weights
from d3human_addon.core.errors import InputError
from d3human_addon.core.geometry.proximity import TriangleProximity


@pytest.fixture(scope="module")
def body(anny_body):
    verts, joints = anny_body.canonical(anny_body.default_shape())
    return verts, joints, anny_body.shell_faces(), anny_body.skinning_weights()


def skirt(rings=60, sections=128, top=0.05, bottom=-0.45):
    """A flared tube around the hips and thighs (open at both ends), canonical anny space."""
    z, a = np.meshgrid(np.linspace(bottom, top, rings), np.linspace(0, 2 * np.pi, sections,
                                                                    endpoint=False), indexing="ij")
    r = 0.17 + 0.1 * (top - z) / (top - bottom)
    verts = np.stack([r * np.cos(a), r * np.sin(a) - 0.02, z], -1).reshape(-1, 3)
    idx = np.arange(rings * sections).reshape(rings, sections)
    nxt = np.roll(idx, -1, axis=1)
    quads = np.stack([idx[:-1], nxt[:-1], nxt[1:], idx[1:]], -1).reshape(-1, 4)
    return verts, np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


def edges_of(faces):
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(e, 1), axis=0)


def test_body_vertices_get_their_own_weights(body):
    verts, _, faces, weights = body
    used = torch.unique(faces)
    got = transfer_skin_weights(verts[used], None, verts, faces, weights)
    assert (got - weights[used]).abs().max() < 1e-3
    # With the shell's own triangles (full vertex array, unused inner vertices included).
    got = transfer_skin_weights(verts, faces, verts, faces, weights)
    assert (got[used] - weights[used]).abs().max() < 1e-3


def test_loose_skirt_is_smooth_and_normalized(body):
    verts, _, faces, weights = body
    sv, sf = skirt()
    got = transfer_skin_weights(sv, sf, verts, faces, weights).numpy()
    assert got.shape == (len(sv), weights.shape[1])
    assert got.min() >= 0 and np.abs(got.sum(1) - 1).max() < 1e-5
    e = edges_of(sf)
    jump = np.abs(got[e[:, 0]] - got[e[:, 1]]).sum(1)
    near = TriangleProximity(verts.numpy(), faces.numpy()).query(sv)
    raw = np.einsum("pc,pcj->pj", near.bary, weights.numpy()[faces.numpy()[near.face]])
    raw_jump = np.abs(raw[e[:, 0]] - raw[e[:, 1]]).sum(1)
    assert raw_jump.max() > 1.5  # nearest-point weights flip between the legs ...
    assert jump.max() < 0.3  # ... the smoothed ones do not
    # Where the skirt hugs the body (waist), the transferred weights are kept.
    close = near.distance < 0.015
    assert close.any() and np.abs(got[close] - raw[close]).sum(1).max() < 0.05


def test_top_k_and_point_cloud(body):
    verts, _, faces, weights = body
    sv, _ = skirt(rings=20, sections=48)
    got = transfer_skin_weights(torch.tensor(sv), None, verts, faces, weights, top_k=4)
    assert ((got > 0).sum(1) <= 4).all() and torch.allclose(got.sum(1), torch.ones(len(sv)))


def test_30k_target_is_fast(body):
    verts, _, faces, weights = body
    sv, sf = skirt(rings=240, sections=128)
    start = time.perf_counter()
    transfer_skin_weights(sv, sf, verts, faces, weights)
    assert time.perf_counter() - start < 20  # a few seconds; generous for a shared machine


def test_bad_inputs(body):
    verts, _, faces, weights = body
    with pytest.raises(InputError, match="body_weights"):
        transfer_skin_weights(verts, None, verts, faces, weights[:10])
    with pytest.raises(InputError, match="target_verts"):
        transfer_skin_weights(verts[:, :2], None, verts, faces, weights)
