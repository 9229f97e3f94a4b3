"""load_sequence(): lazy per-frame access with the documented dtypes and shapes."""

import json
import subprocess
import sys

import numpy as np
import pytest

from d3human_addon.core.errors import InputError
from d3human_addon.core.io.sequence import load_sequence
from tests.core.io.io_testkit import (FRAMES, HEIGHT, WIDTH, camera, label_map, make_sequence,
                                      rgb_frame, sphere_normals)
from tests.helpers import ROOT


@pytest.fixture(scope="module")
def seq_path(tmp_path_factory):
    return make_sequence(tmp_path_factory.mktemp("seq") / "seq")


def test_frames_have_documented_types(seq_path):
    seq = load_sequence(seq_path)
    assert (len(seq), seq.width, seq.height, seq.body_model) == (FRAMES, WIDTH, HEIGHT, "anny")
    frame = seq[3]
    assert frame.image.dtype == np.uint8 and frame.image.shape == (HEIGHT, WIDTH, 3)
    np.testing.assert_array_equal(frame.image, rgb_frame(WIDTH, HEIGHT, 3))  # RGB, not BGR
    np.testing.assert_array_equal(frame.mask, label_map(WIDTH, HEIGHT, 3))
    assert frame.normals.dtype == np.float32 and frame.normals.shape == (HEIGHT, WIDTH, 3)
    length = np.linalg.norm(frame.normals, axis=2)
    np.testing.assert_allclose(length, 1.0, atol=1e-5)
    assert np.abs(frame.normals - sphere_normals(WIDTH, HEIGHT)).max() < 0.02
    K, T = camera()
    np.testing.assert_array_equal(frame.K, K)
    np.testing.assert_array_equal(frame.world_to_camera, T)
    assert frame.K.dtype == np.float64


def test_cameras_and_motion(seq_path):
    seq = load_sequence(seq_path)
    Ks, Ts = seq.cameras()
    assert Ks.shape == (FRAMES, 3, 3) and Ts.shape == (FRAMES, 4, 4)
    motion = seq.motion
    assert motion["body_model"] == "anny"
    assert motion["pose"].shape == (FRAMES, 104, 4, 4) and motion["pose"].dtype == np.float32
    assert len(motion["bone_labels"]) == 104 and motion["bone_labels"][0] == "bone_000"


def test_to_torch(seq_path):
    torch = pytest.importorskip("torch")
    tensors = load_sequence(seq_path)[0].to_torch()
    assert tensors["image"].dtype == torch.float32 and float(tensors["image"].max()) <= 1.0
    assert tensors["K"].shape == (3, 3) and tensors["mask"].dtype == torch.uint8


def test_out_of_range_frame(seq_path):
    with pytest.raises(IndexError):
        load_sequence(seq_path).image(FRAMES)


def test_invalid_folder_is_refused_with_every_error(seq_path, tmp_path):
    import shutil
    root = shutil.copytree(seq_path, tmp_path / "bad")
    (root / "masks" / "000001.png").unlink()
    (root / "camera.json").write_text(json.dumps({"K": [[0, 0, 0]] * 3,
                                                  "world_to_camera": np.eye(4).tolist()}))
    with pytest.raises(InputError) as info:
        load_sequence(root)
    assert "masks/000001.png" in str(info.value) and "camera.json" in str(info.value)


def test_sequence_module_is_torch_free():
    code = ("import sys; import d3human_addon.core.io.sequence, d3human_addon.core.io.importers;"
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert out.stdout.strip() == "False", out.stderr
