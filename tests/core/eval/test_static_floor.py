"""The fixed-shape floor of a moving garment, on cases whose answer is known in closed form."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from d3human_addon.core.eval.static_floor import least_squares_static_shape, pose, static_floor

from .test_eval_chamfer import plane


def rigid_transforms(frames, bones, seed=0):
    rng = np.random.default_rng(seed)
    out = np.tile(np.eye(4), (frames, bones, 1, 1))
    out[..., :3, :3] = Rotation.random(frames * bones, random_state=seed).as_matrix().reshape(
        frames, bones, 3, 3)
    out[..., :3, 3] = rng.normal(0, 0.5, (frames, bones, 3))
    return out


def two_bone_weights(verts):
    """Weights blending two bones along x, so the posed plane bends (not a rigid motion)."""
    a = np.clip(verts[:, 0], 0, 1)
    return np.stack([a, 1 - a], 1)


def test_a_shape_changed_once_for_all_frames_is_found_exactly():
    verts, faces = plane(n=12)
    weights = two_bone_weights(verts)
    transforms = rigid_transforms(6, 2)
    changed = verts + [0.0, 0.0, 0.01] + 0.02 * np.sin(3 * verts[:, :1])
    truth = pose(changed, weights, transforms)
    assert np.abs(least_squares_static_shape(truth, weights, transforms) - changed).max() < 1e-9
    floor = static_floor(verts, faces, weights, transforms, truth, scored=[0, 5], samples=5000)
    assert [f.frame for f in floor] == [0, 5]
    for f in floor:
        assert f.static.cd_mm < 0.01  # identical surfaces, up to float32 positions
        assert f.rest.cd_mm > 5.0


def test_a_swing_about_the_rest_shape_leaves_its_own_size():
    # One rigid bone; the garment swings +-1 cm along its normal, evenly: the best fixed
    # shape is the rest shape and every frame stays 1 cm from it.
    verts, faces = plane(n=12)
    weights = np.ones((len(verts), 1))
    transforms = rigid_transforms(4, 1, seed=3)
    swing = np.array([1.0, -1.0, 1.0, -1.0]) * 0.01
    truth = np.stack([pose(verts + [0.0, 0.0, s], weights, transforms[t:t + 1])[0]
                      for t, s in enumerate(swing)])
    assert np.abs(least_squares_static_shape(truth, weights, transforms) - verts).max() < 1e-9
    for f in static_floor(verts, faces, weights, transforms, truth, samples=5000):
        assert f.static.cd_mm == pytest.approx(10.0, abs=1e-6)
        assert f.rest.cd_mm == pytest.approx(10.0, abs=1e-6)


def test_frames_that_do_not_match_the_garment_are_refused():
    verts, faces = plane(n=4)
    transforms = rigid_transforms(3, 1)
    with pytest.raises(ValueError, match="frames"):
        static_floor(verts, faces, np.ones((len(verts), 1)), transforms,
                     np.zeros((2, len(verts), 3)))
