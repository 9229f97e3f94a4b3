"""Linear blend skinning (dense and sparse weights) against a per-point loop and anny's own
forward."""

import pytest
import torch

from d3human_addon.core.body.lbs import linear_blend_skinning, sparse_skin_weights
from tests.core.body.lbs_reference import lbs_reference


def random_case(batch=3, points=7, bones=5, dtype=torch.float64):
    gen = torch.Generator().manual_seed(0)
    t = torch.randn(batch, bones, 4, 4, generator=gen, dtype=dtype)
    t[:, :, 3] = torch.tensor([0, 0, 0, 1], dtype=dtype)
    w = torch.rand(points, bones, generator=gen, dtype=dtype)
    return torch.randn(points, 3, generator=gen, dtype=dtype), w / w.sum(1, keepdim=True), t


def sparse_case(points=7, bones=5, k=3):
    """Bone indices with repeats (as the field's surface rows carry) and their weights."""
    gen = torch.Generator().manual_seed(1)
    idx = torch.randint(0, bones, (points, k), generator=gen)
    w = torch.rand(points, k, generator=gen, dtype=torch.float64)
    return idx, w / w.sum(1, keepdim=True)


def test_dense_matches_reference():
    x, w, t = random_case()
    xb = torch.randn(3, 7, 3, dtype=torch.float64)
    assert torch.allclose(linear_blend_skinning(x, w, t), lbs_reference(x, w, t))
    assert torch.allclose(linear_blend_skinning(xb, w, t), lbs_reference(xb, w, t))
    assert torch.allclose(linear_blend_skinning(xb, w, t[:1]), lbs_reference(xb, w, t[:1]))


def test_sparse_matches_reference():
    x, _, t = random_case()
    idx, w = sparse_case()
    xb = torch.randn(3, 7, 3, dtype=torch.float64)
    assert torch.allclose(linear_blend_skinning(x, w, t, idx), lbs_reference(x, w, t, idx))
    assert torch.allclose(linear_blend_skinning(xb, w, t, idx), lbs_reference(xb, w, t, idx))
    assert torch.allclose(linear_blend_skinning(xb, w, t[:1], idx),
                          lbs_reference(xb, w, t[:1], idx))


def test_affine_rows_alone_pose_the_same():
    x, w, t = random_case()
    idx, ws = sparse_case()
    assert torch.equal(linear_blend_skinning(x, w, t[:, :, :3]), linear_blend_skinning(x, w, t))
    assert torch.equal(linear_blend_skinning(x, ws, t[:, :, :3], idx),
                       linear_blend_skinning(x, ws, t, idx))


def test_sparse_with_every_bone_equals_dense():
    x, w, t = random_case()
    idx, kept = sparse_skin_weights(w, k=w.shape[1])
    assert torch.allclose(linear_blend_skinning(x, kept, t, idx), linear_blend_skinning(x, w, t))


def test_gradcheck_both_layouts():
    x, w, t = random_case(batch=2, points=4, bones=3)
    xb = torch.randn(2, 4, 3, dtype=torch.float64)
    args = (xb.requires_grad_(), w.requires_grad_(), t.requires_grad_())
    assert torch.autograd.gradcheck(linear_blend_skinning, args)
    idx, ws = sparse_case(points=4, bones=3, k=2)
    ws.requires_grad_()
    assert torch.autograd.gradcheck(lambda p, a, b: linear_blend_skinning(p, a, b, idx),
                                    (x.requires_grad_(), ws, t))


def test_sparse_skin_weights_keeps_the_largest_and_renormalizes():
    dense = torch.tensor([[0.1, 0.5, 0.05, 0.35], [0.2, 0.3, 0.4, 0.1]])
    idx, w = sparse_skin_weights(dense, k=2)
    assert idx.tolist() == [[1, 3], [2, 1]]
    assert torch.allclose(w.sum(1), torch.ones(2))
    assert torch.allclose(w[0], torch.tensor([0.5, 0.35]) / 0.85)
    assert sparse_skin_weights(dense, k=9)[0].shape == (2, 4)


def test_shape_mismatches_are_input_errors():
    x, w, t = random_case()
    with pytest.raises(ValueError, match="P = 7"):
        linear_blend_skinning(x, w[:5], t)
    with pytest.raises(ValueError, match="4 bones"):
        linear_blend_skinning(x, w[:, :4], t)
    idx, ws = sparse_case()
    with pytest.raises(ValueError, match="same shape"):
        linear_blend_skinning(x, ws, t, idx[:, :2])


def test_both_layouts_match_anny_forward(anny_body, anny64):
    gen = torch.Generator().manual_seed(3)
    shape = torch.rand(6, generator=gen)
    aa = torch.randn(2, anny_body.num_bones, 3, generator=gen) * 0.4
    pose = anny_body.pose_from_axis_angle(aa, None, shape)
    transforms = anny_body.forward(shape, pose).bone_transforms
    verts, _ = anny_body.canonical(shape)
    weights = anny_body.skinning_weights()
    theirs = anny64(pose.double(), phenotype_kwargs=shape[None].double())["vertices"]
    dense = linear_blend_skinning(verts, weights, transforms)
    assert (dense.double() - theirs).abs().max() < 1e-5
    idx, w = sparse_skin_weights(weights, k=anny_body.num_bones)
    sparse = linear_blend_skinning(verts, w, transforms, idx)
    assert (sparse.double() - theirs).abs().max() < 1e-5
