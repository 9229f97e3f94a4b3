"""Shell extraction of the body-model interface."""

import torch

from d3human_addon.core.body.model import largest_component_faces


def test_largest_component():
    faces = torch.tensor([[0, 1, 2], [0, 2, 3], [4, 5, 6]])
    assert largest_component_faces(faces).tolist() == [[0, 1, 2], [0, 2, 3]]
