"""The authors'-release importer on a small folder written in their layout."""

import json

import numpy as np
import pytest

from d3human_addon.core.errors import InputError
from d3human_addon.core.io import importers as imp
from d3human_addon.core.io.cameras import scale_intrinsics
from d3human_addon.core.io.importers import FrameRange
from d3human_addon.core.io.sequence import load_sequence, validate
from tests.core.io.io_testkit import encode_normals_bgr, person_masks, sphere_normals, write_png
from tests.core.io.test_io_importers import _blob_image, _centroid, _project

N, W, H = 5, 80, 60           # their images
CAM_W, CAM_H = 160, 120       # cameras.npz describes the full-resolution camera
POINT = np.array([0.12, -0.05, 0.3])


def _release(root, n=N, key_list=None):
    rng = np.random.default_rng(3)
    intrinsic = np.eye(4)
    intrinsic[:3, :3] = [[151.37, 0, 81.63], [0, 152.91, 58.27], [0, 0, 1]]
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R *= np.sign(np.linalg.det(R))
    extrinsic = np.eye(4)
    extrinsic[:3, :3], extrinsic[:3, 3] = R, [0.02, 0.1, 2.7]
    (root / "smplx" / "smplx_optimized").mkdir(parents=True)
    np.savez(root / "smplx" / "cameras.npz", intrinsic=intrinsic, extrinsic=extrinsic,
             height=np.array(CAM_H), width=np.array(CAM_W))
    params = {"root_pose": rng.normal(size=(n, 3)), "body_pose": rng.normal(size=(n, 21, 3)),
              "jaw_pose": rng.normal(size=(n, 3)), "leye_pose": rng.normal(size=(n, 3)),
              "reye_pose": rng.normal(size=(n, 3)), "lhand_pose": rng.normal(size=(n, 45)),
              "rhand_pose": rng.normal(size=(n, 45)), "expr": rng.normal(size=(n, 50)),
              "trans": rng.normal(size=(n, 3))}
    params = {k: v.astype(np.float32) for k, v in params.items()}
    np.savez(root / "smplx" / "merged_smplx.npz", **params)
    shape = rng.normal(size=(1, 100)).astype(np.float32)
    (root / "smplx" / "smplx_optimized" / "shape_param.json").write_text(
        json.dumps(shape.tolist()))
    (root / "smplx" / "smplx_optimized" / "joint_offset.json").write_text(
        json.dumps(np.zeros((1, 55, 3)).tolist()))
    K_img = scale_intrinsics(intrinsic[:3, :3], (CAM_W, CAM_H), (W, H))
    image = _blob_image((W, H), _project(K_img, extrinsic, POINT), sigma=4)
    n_gl = sphere_normals(W, H) * np.array([1, -1, -1], np.float32)
    for i in range(n):
        write_png(root / "images" / f"{i:05d}.png", image)
        full, cloth, body = person_masks(W, H, i)
        for folder, mask in (("all", full), ("all_cloth_mask", cloth), ("all_body_mask", body)):
            write_png(root / folder / f"{i:05d}.png", mask.astype(np.uint8) * 255)
        write_png(root / "normal" / f"{i:05d}.png", encode_normals_bgr(n_gl))
    if key_list:
        (root / "key.list").write_text("\n".join(map(str, key_list)) + "\n")
    return params, shape, intrinsic, extrinsic


def test_release_round_trip(tmp_path):
    src = tmp_path / "female-3-casual"
    params, shape, intrinsic, extrinsic = _release(src)
    seq_path = imp.import_release(src, tmp_path / "seq")
    report = validate(seq_path)
    assert report.ok, report.format_text()
    seq = load_sequence(seq_path)
    assert (seq.frames, seq.width, seq.height, seq.body_model) == (N, W, H, "smplx")
    K, T = seq.camera(2)
    # exact: K only rescaled from 160x120 to 80x60, never floored
    np.testing.assert_array_equal(K, scale_intrinsics(intrinsic[:3, :3], (CAM_W, CAM_H), (W, H)))
    assert K[0, 0] == pytest.approx(151.37 / 2) and K[0, 2] == pytest.approx(40.565)
    np.testing.assert_array_equal(T, extrinsic)
    m = seq.motion
    assert m["gender"] == "female"
    for theirs, ours in (("root_pose", "global_orient"), ("jaw_pose", "jaw_pose"),
                         ("leye_pose", "leye_pose"), ("reye_pose", "reye_pose"),
                         ("lhand_pose", "left_hand_pose"), ("rhand_pose", "right_hand_pose"),
                         ("expr", "expression"), ("trans", "transl")):
        np.testing.assert_array_equal(m[ours], params[theirs])
    np.testing.assert_array_equal(m["body_pose"], params["body_pose"].reshape(N, 63))
    np.testing.assert_array_equal(m["betas"], shape.reshape(100))
    assert m["exavatar_joint_offset"].shape == (1, 55, 3)
    # normals arrive in OpenCV camera axes, masks as labels
    assert np.abs(seq.normals(0) - sphere_normals(W, H)).max() < 0.02
    assert set(np.unique(seq.mask(0))) == {0, 1, 2}


def test_release_key_list_range_and_resize_reprojects(tmp_path):
    src = tmp_path / "male-1-sport"
    params, _, _, extrinsic = _release(src, key_list=[1, 3])
    seq_path = imp.import_release(src, tmp_path / "seq", resolution=50)
    seq = load_sequence(seq_path)
    assert (seq.frames, seq.width, seq.height) == (3, 50, 38)  # 60 * 50 / 80 = 37.5 -> 38
    np.testing.assert_array_equal(seq.motion["transl"], params["trans"][1:4])
    assert seq.motion["gender"] == "male"
    K, T = seq.camera(0)
    found = _centroid(seq.image(0))
    assert np.abs(_project(K, T, POINT) - found).max() < 0.1
    seq2 = load_sequence(imp.import_release(src, tmp_path / "seq2", frames=FrameRange(0, 5, 2),
                                            gender="neutral"))
    np.testing.assert_array_equal(seq2.motion["transl"], params["trans"][[0, 2, 4]])


def test_release_errors_leave_nothing(tmp_path):
    src = tmp_path / "subject"
    _release(src)
    (src / "all_body_mask" / "00004.png").unlink()
    with pytest.raises(InputError, match="all_body_mask"):
        imp.import_release(src, tmp_path / "seq")
    assert not (tmp_path / "seq").exists()
    np.savez(src / "smplx" / "cameras.npz", intrinsic=np.eye(3), extrinsic=np.eye(4) * 2,
             height=np.array(CAM_H), width=np.array(CAM_W))
    with pytest.raises(InputError, match="cameras.npz"):
        imp.import_release(src, tmp_path / "seq")
    with pytest.raises(InputError, match="merged_smplx"):
        imp.import_release(tmp_path, tmp_path / "seq")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["subject"]
