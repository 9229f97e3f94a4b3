"""Loss terms against analytic values."""

import numpy as np
import torch
import trimesh

from d3human_addon.core.geometry.hmsdf import BODY, CLOTH
from d3human_addon.core.geometry.sdf import MeshSDF
from d3human_addon.core.geometry.tetgrid import build_band_grid
from d3human_addon.core.recon.template import losses as L


def sphere_grid(radius=0.2, cell=0.02):
    sdf = lambda p: np.linalg.norm(p, axis=1) - radius  # noqa: E731
    return build_band_grid(sdf, [-0.35] * 3, [0.35] * 3, cell, 0.06, use_cache=False)


def test_eikonal_is_zero_for_a_linear_distance_and_positive_otherwise():
    grid = sphere_grid()
    op = L.tet_gradient_operator(grid)
    plane = grid.verts @ torch.tensor([0.6, 0.0, 0.8])         # |grad| = 1 exactly
    assert L.eikonal_loss(plane, grid, op).item() < 1e-10
    doubled = 2.0 * plane                                       # |grad| = 2 -> (2 - 1)^2 = 1
    assert abs(L.eikonal_loss(doubled, grid, op).item() - 1.0) < 1e-5
    # The sphere's own SDF sampled on the grid is close to a distance field.
    assert L.eikonal_loss(grid.sdf, grid, op).item() < 0.01


def test_hmsdf_label_loss_is_occlusion_aware_and_trains_both_sides():
    hm = torch.zeros(1, 2, 2, requires_grad=True)
    labels = torch.tensor([[[CLOTH, BODY], [0, CLOTH]]])
    covered = torch.tensor([[[True, True], [True, False]]])
    loss = L.hmsdf_label_loss(hm, labels, covered, clamp=1.0)
    assert abs(loss.item() - 1.0) < 1e-6                        # 0.5 * 1 + 0.5 * 1
    loss.backward()
    g = hm.grad[0]
    assert g[0, 0] < 0 and g[0, 1] > 0                          # clothing up, body down
    assert g[1, 0] == 0 and g[1, 1] == 0                        # background, uncovered


def test_hmsdf_label_band_leaves_out_the_seam_only():
    # Columns 0-3 clothing, 4-7 body, a background row below: with band 1 the columns 3
    # and 4 next to the seam drop out; the background next to clothing does not matter.
    labels = torch.full((1, 4, 8), CLOTH)
    labels[0, :, 4:] = BODY
    labels[0, 3] = 0
    covered = torch.ones(1, 4, 8, dtype=torch.bool)
    hm = torch.zeros(1, 4, 8, requires_grad=True)
    L.hmsdf_label_loss(hm, labels, covered, clamp=1.0, band=1).backward()
    trained = hm.grad[0] != 0
    assert trained[:3, [0, 1, 2, 5, 6, 7]].all()
    assert not trained[:, 3:5].any() and not trained[3].any()
    hm.grad = None
    L.hmsdf_label_loss(hm, labels, covered, clamp=1.0, band=2).backward()
    assert (hm.grad[0] != 0)[:3].sum(1).tolist() == [4, 4, 4]   # columns 0, 1, 6, 7


def test_hole_terms_follow_the_paper():
    hm = torch.tensor([-0.5, 0.0, 0.05, 0.5], requires_grad=True)
    opening = L.hole_opening_loss(hm)                           # only hm >= 0 counts
    huber = torch.nn.functional.huber_loss(hm[1:], torch.zeros(3), reduction="mean",
                                           delta=L.HUBER_DELTA)
    assert torch.allclose(opening, huber)
    # With a margin, clothing is pulled below the cut: values down to -margin count.
    pulled = L.hole_opening_loss(hm, margin=0.1)
    assert torch.allclose(pulled, torch.nn.functional.huber_loss(
        hm[1:] + 0.1, torch.zeros(3), reduction="mean", delta=L.HUBER_DELTA))
    (g,) = torch.autograd.grad(pulled, hm)
    assert g[0] == 0 and bool((g[1:] > 0).all())               # hm = 0 is pushed below 0
    visible = torch.tensor([True, True, True, False])
    reg = L.hole_regularization_loss(hm, visible, epsilon=0.05)  # visible and near the cut
    expected = torch.nn.functional.huber_loss(hm[1:3] - 0.05, torch.zeros(2), reduction="mean",
                                              delta=L.HUBER_DELTA)
    assert torch.allclose(reg, expected)


def test_image_losses():
    sil = torch.tensor([[[1.0, 0.5]]])
    person = torch.tensor([[[1.0, 0.0]]])
    assert abs(L.mask_loss(sil, person).item() - 0.125) < 1e-7
    n = torch.tensor([[[[0.0, 0.0, -2.0], [1.0, 0.0, 0.0]]]])   # rendered, not unit
    target = torch.tensor([[[[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]]]])
    valid = torch.tensor([[[True, True]]])
    assert abs(L.normal_loss(n, target, valid).item() - 0.5) < 1e-6
    rgb = L.rgb_loss(torch.ones(1, 1, 2, 3), torch.zeros(1, 1, 2, 3), torch.tensor([[[True,
                                                                                    False]]]))
    assert abs(rgb.item() - 1.0) < 1e-6
    empty = L.rgb_loss(torch.ones(1, 1, 2, 3), torch.zeros(1, 1, 2, 3),
                       torch.zeros(1, 1, 2, dtype=torch.bool))
    assert empty.item() == 0.0


def test_skin_loss_measures_the_body_side_against_the_body_model():
    """Points on a sphere 1% larger than a 0.5 m body-model sphere: the body side is 5 mm
    out (0.25 cm^2); clothing points and points beyond the reach do not count, and the
    gradient shrinks the skin radially onto the model."""
    model = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
    sdf = MeshSDF(model.vertices, model.faces)
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(400, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    radius = np.full(400, 0.505)
    radius[300:] = 0.6  # 10 cm out: not skin the model describes
    points = torch.tensor(dirs * radius[:, None], dtype=torch.float32, requires_grad=True)
    hm = torch.full((400,), -0.1)
    hm[:100] = 0.1  # clothing
    signed, closest = sdf.query(points.detach().numpy())
    loss = L.skin_loss(points, hm, torch.tensor(closest, dtype=torch.float32),
                       torch.tensor(np.abs(signed), dtype=torch.float32), reach=0.02)
    # The icosphere's faces lie up to ~0.3 mm inside the round sphere.
    assert abs(loss.item() - 0.25) < 0.02
    loss.backward()
    grad = points.grad.numpy()
    assert np.abs(grad[:100]).max() == 0 and np.abs(grad[300:]).max() == 0
    radial = np.einsum("ij,ij->i", grad[100:300], dirs[100:300])
    assert (radial > 0).all()  # descending the gradient moves the skin inwards
    assert np.linalg.norm(grad[100:300] - radial[:, None] * dirs[100:300], axis=1).max() \
        < 0.1 * radial.min()
