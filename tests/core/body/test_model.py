"""BodyModel.skin against the plain LBS formula; shell extraction."""

import torch

from d3human_addon.core.body.model import BodyModel, largest_component_faces


def lbs_reference(points, weights, transforms):
    """sum_j w_pj T_j [x_p, 1], written out with homogeneous coordinates."""
    if points.dim() == 2:
        points = points.expand(transforms.shape[0], -1, -1)
    homo = torch.cat([points, torch.ones_like(points[..., :1])], -1)
    per_bone = torch.einsum("bjrc,bpc->bpjr", transforms[:, :, :3, :], homo)
    return torch.einsum("pj,bpjr->bpr", weights, per_bone)


def random_case(batch=3, points=7, bones=5, dtype=torch.float64):
    gen = torch.Generator().manual_seed(0)
    t = torch.randn(batch, bones, 4, 4, generator=gen, dtype=dtype)
    t[:, :, 3] = torch.tensor([0, 0, 0, 1], dtype=dtype)
    w = torch.rand(points, bones, generator=gen, dtype=dtype)
    return torch.randn(points, 3, generator=gen, dtype=dtype), w / w.sum(1, keepdim=True), t


def test_skin_matches_reference_and_gradcheck():
    x, w, t = random_case()
    assert torch.allclose(BodyModel.skin(x, w, t), lbs_reference(x, w, t))
    xb = torch.randn(3, 7, 3, dtype=torch.float64)
    assert torch.allclose(BodyModel.skin(xb, w, t), lbs_reference(xb, w, t))
    assert torch.allclose(BodyModel.skin(xb, w, t[:1]), lbs_reference(xb, w, t[:1].expand(3, -1, -1, -1)))
    args = (xb.requires_grad_(), w.requires_grad_(), t.requires_grad_())
    assert torch.autograd.gradcheck(BodyModel.skin, args)


def test_largest_component():
    faces = torch.tensor([[0, 1, 2], [0, 2, 3], [4, 5, 6]])
    assert largest_component_faces(faces).tolist() == [[0, 1, 2], [0, 2, 3]]
