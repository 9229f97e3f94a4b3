"""motion.npz reading/writing: safe loading and clear errors."""

import numpy as np
import pytest

from d3human_addon.core.body import load_motion, save_motion, validate_motion
from d3human_addon.core.errors import InputError


def smpl_motion(n=4):
    return {"betas": np.zeros(10), "poses": np.zeros((n, 72)), "trans": np.zeros((n, 3))}


def test_roundtrip_types(tmp_path):
    path = tmp_path / "motion.npz"
    save_motion(path, "smpl", gender="female", **smpl_motion())
    out = load_motion(path)
    assert str(out["body_model"]) == "smpl" and str(out["gender"]) == "female"
    assert out["poses"].dtype == np.float32 and out["poses"].shape == (4, 72)
    assert not list(tmp_path.glob(".motion*"))  # no temporary left behind


def test_object_arrays_refused(tmp_path):
    path = tmp_path / "evil.npz"
    np.savez(path, body_model=np.array(["smpl"], dtype=object), **smpl_motion())
    with pytest.raises(InputError, match="evil.npz"):
        load_motion(path)


@pytest.mark.parametrize("change, message", [
    ({"poses": np.zeros((4, 69))}, "poses"),
    ({"trans": np.zeros((3, 3))}, "frames"),
    ({"poses": np.full((4, 72), np.nan)}, "NaN"),
    ({"body_model": np.array("mano")}, "mano"),
])
def test_bad_motion(change, message):
    motion = dict(body_model=np.array("smpl"), **smpl_motion())
    motion.update(change)
    with pytest.raises(InputError, match=message):
        validate_motion(motion, "seq/motion.npz")


def test_missing_key_and_file(tmp_path):
    with pytest.raises(InputError, match="'trans'"):
        validate_motion({"body_model": np.array("smpl"), "betas": np.zeros(2),
                         "poses": np.zeros((1, 72))})
    with pytest.raises(InputError, match="not found"):
        load_motion(tmp_path / "nope.npz")
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        validate_motion({"body_model": np.array("anny"), "bone_labels": np.array(["a"] * 104),
                         "phenotype": np.full(6, 2.0), "pose": np.zeros((1, 104, 4, 4))})
