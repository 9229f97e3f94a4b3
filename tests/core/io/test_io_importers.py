"""Importers: video, image folder, frame ranges, resizing with K, masks, normals, cameras."""

import json
import shutil

import cv2
import numpy as np
import pytest

from d3human_addon.core.errors import InputError
from d3human_addon.core.io import importers as imp
from d3human_addon.core.io.cameras import intrinsics_from_fov, scale_intrinsics
from d3human_addon.core.io.importers import FrameRange
from d3human_addon.core.io.sequence import Sequence, load_sequence, validate
from tests.core.io.io_testkit import (label_map, make_sequence, motion, numbered_frames,
                                      person_masks, sphere_normals, encode_normals_bgr,
                                      write_png, write_video)


def _grey_levels(seq_path):
    seq = Sequence(seq_path)
    return [float(seq.image(i).mean()) for i in range(seq.frames)]


@pytest.mark.parametrize("suffix", [".mp4", ".avi"])
def test_video_import(tmp_path, suffix):
    video = write_video(tmp_path / f"clip{suffix}", numbered_frames(10, 64, 48))
    out = imp.import_video(video, tmp_path / "seq")
    meta = json.loads((out / "sequence.json").read_text())
    assert (meta["frames"], meta["width"], meta["height"], meta["fps"]) == (10, 64, 48, 25.0)
    levels = _grey_levels(out)
    np.testing.assert_allclose(levels, [10 * i + 20 for i in range(10)], atol=4)
    seq = Sequence(out)  # no masks/motion yet, so no full validation
    K, T = seq.camera(0)
    np.testing.assert_allclose(K, intrinsics_from_fov(64, 48, imp.DEFAULT_FOV_DEG))
    assert not validate(out).ok  # masks and motion still missing


def test_video_frame_range_and_stride(tmp_path):
    video = write_video(tmp_path / "clip.avi", numbered_frames(12, 32, 32))
    out = imp.import_video(video, tmp_path / "seq", frames=FrameRange.parse("1:9:3"))
    np.testing.assert_allclose(_grey_levels(out), [30, 60, 90], atol=4)
    meta = json.loads((out / "sequence.json").read_text())
    assert meta["fps"] == pytest.approx(25.0 / 3)
    assert meta["import"]["source_frames"] == {"start": 1, "stop": 8, "step": 3}


def test_image_folder_natural_order_range_and_formats(tmp_path):
    src = tmp_path / "frames"
    for i, frame in enumerate(numbered_frames(12, 40, 30)):
        ext = ".jpg" if i % 2 else ".png"
        ok, buf = cv2.imencode(ext, frame)
        (src / f"frame{i + 1}{ext}").parent.mkdir(exist_ok=True)
        (src / f"frame{i + 1}{ext}").write_bytes(buf.tobytes())
    out = imp.import_images(src, tmp_path / "seq", frames=FrameRange.parse("::5"), fps=12)
    np.testing.assert_allclose(_grey_levels(out), [20, 70, 120], atol=3)
    assert json.loads((out / "sequence.json").read_text())["fps"] == 12


def test_frame_range_parsing():
    assert FrameRange.parse("0:100:2") == FrameRange(0, 100, 2)
    assert FrameRange.parse(":50") == FrameRange(0, 50, 1)
    assert FrameRange.parse("7").indices(20) == [7]
    assert FrameRange.parse("5:").indices(8) == [5, 6, 7]
    for bad in ("a:b", "1:2:0", "-1:4"):
        with pytest.raises(InputError):
            FrameRange.parse(bad)


def _blob_image(size, centre, sigma=5.0):
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    blob = np.exp(-((xx - centre[0]) ** 2 + (yy - centre[1]) ** 2) / (2 * sigma ** 2))
    return np.repeat((blob * 250).astype(np.uint8)[:, :, None], 3, axis=2)


def _centroid(rgb):
    weight = rgb[:, :, 0].astype(np.float64)
    yy, xx = np.mgrid[0:rgb.shape[0], 0:rgb.shape[1]]
    return np.array([(weight * xx).sum(), (weight * yy).sum()]) / weight.sum()


def _project(K, T, X):
    cam = T[:3, :3] @ X + T[:3, 3]
    uv = K @ (cam / cam[2])
    return uv[:2]


def test_resize_keeps_aspect_and_scales_K_reprojection(tmp_path):
    """A point's projection with the scaled K lands on its blob in the resized image."""
    K0 = np.array([[180.0, 0, 97.3], [0, 175.0, 61.8], [0, 0, 1]])
    T0 = np.eye(4)
    T0[:3, 3] = [0.05, -0.1, 2.5]
    X = np.array([0.21, 0.13, 0.4])
    src = tmp_path / "frames"
    src.mkdir()
    uv0 = _project(K0, T0, X)
    for i in range(2):
        write_png(src / f"{i}.png", _blob_image((200, 120), uv0))
    seq = imp.import_images(src, tmp_path / "seq", resolution=77)
    meta = json.loads((seq / "sequence.json").read_text())
    assert (meta["width"], meta["height"]) == (77, 46)  # 120 * 77 / 200 = 46.2
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps({"fx": 180.0, "fy": 175.0, "cx": 97.3, "cy": 61.8,
                               "width": 200, "height": 120, "world_to_camera": T0.tolist()}))
    imp.import_camera_json(seq, cam)
    K, T = Sequence(seq).camera(1)
    uv = _project(K, T, X)
    found = _centroid(Sequence(seq).image(1))
    assert np.abs(uv - found).max() < 0.08, (uv, found)
    # The half-pixel term matters: scaling cx, cy without it misses by ~0.3 px.
    naive = K.copy()
    naive[:2, 2] = K0[:2, 2] * np.array([77 / 200, 46 / 120])
    assert np.abs(_project(naive, T, X) - found).max() > 0.2


def test_camera_json_without_size_on_resized_sequence_is_refused(tmp_path):
    src = tmp_path / "frames"
    write_png(src / "0.png", np.zeros((40, 80, 3), np.uint8))
    seq = imp.import_images(src, tmp_path / "seq", resolution=40)
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps({"fx": 50, "fy": 50, "cx": 40, "cy": 20}))
    with pytest.raises(InputError, match="width"):
        imp.import_camera_json(seq, cam)


def test_camera_json_variants(tmp_path):
    seq = make_sequence(tmp_path / "seq", frames=3)
    R = cv2.Rodrigues(np.array([0.1, -0.2, 0.3]))[0]
    t = [0.1, 0.2, 3.0]
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = R.T, -R.T @ t
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps({"fx": 70, "fy": 71, "cx": 30, "cy": 22, "frames": [
        {"R": R.tolist(), "t": t}, {"camera_to_world": c2w.tolist()},
        {"R": R.tolist(), "t": t, "fx": 90}]}))
    with pytest.raises(InputError, match="already exists"):
        imp.import_camera_json(seq, cam)
    imp.import_camera_json(seq, cam, overwrite=True)
    Ks, Ts = Sequence(seq).cameras()
    np.testing.assert_allclose(Ts[0], Ts[1], atol=1e-12)
    np.testing.assert_allclose(Ts[0][:3, :3], R)
    assert Ks[2][0, 0] == 90 and Ks[0][0, 0] == 70 and Ks[0][1, 1] == 71
    assert validate(seq).ok


def test_no_calibration_default_is_level_and_replaceable(tmp_path):
    write_png(tmp_path / "frames" / "0.png", np.zeros((30, 40, 3), np.uint8))
    seq = imp.import_images(tmp_path / "frames", tmp_path / "seq", fov=50)
    K, T = Sequence(seq).camera(0)
    assert K[0, 0] == pytest.approx(20 / np.tan(np.radians(25)))
    assert (K[0, 2], K[1, 2]) == (19.5, 14.5)
    np.testing.assert_allclose(T[:3, :3] @ [0, 0, 1], [0, -1, 0])  # world up = image up
    np.testing.assert_allclose(T[:3, :3] @ [0, 1, 0], [0, 0, 1])   # looks along +Y
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps({"fx": 30, "fy": 30, "cx": 20, "cy": 15}))
    imp.import_camera_json(seq, cam)  # the assumed camera needs no --overwrite
    assert Sequence(seq).camera(0)[0][0, 0] == 30


def _mask_sources(root, size, count, scale=1):
    w, h = size[0] * scale, size[1] * scale
    for i in range(count):
        full, cloth, body = person_masks(w, h, i)
        for name, m in (("masks_full", full), ("masks_cloth", cloth), ("masks_body", body)):
            write_png(root / name / f"{i:05d}.png", m.astype(np.uint8) * 255)
    return root


def _images_only(tmp_path, frames=4, size=(64, 48)):
    seq = make_sequence(tmp_path / "seq", frames=frames, width=size[0], height=size[1])
    shutil.rmtree(seq / "masks")
    return seq


def test_masks_overlap_rule(tmp_path):
    seq = _images_only(tmp_path)
    src = tmp_path / "sam2"
    h, w = 48, 64
    full = np.zeros((h, w), bool)
    full[8:40, 16:48] = True
    cloth = np.zeros_like(full)
    cloth[4:24, 16:48] = True          # reaches above the person: cut by the full mask
    body = np.zeros_like(full)
    body[20:30, 16:48] = True          # overlaps clothing on rows 20..23
    # rows 30..39 are in the person but in neither mask: nearest claimed label (body)
    body[36:40, 16:20] = True
    cloth[36:40, 44:48] = True
    for i in range(4):
        for name, m in (("masks_full", full), ("masks_cloth", cloth), ("masks_body", body)):
            write_png(src / name / f"{i}.png", m.astype(np.uint8) * 255)
    imp.import_masks(seq, **imp.find_mask_folders(src))
    labels = Sequence(seq).mask(0)
    assert labels[5, 20] == 0              # clothing outside the full mask
    assert labels[22, 30] == 2             # overlap: clothing wins
    assert labels[26, 30] == 1
    assert labels[31, 30] == 1             # gap next to body
    assert labels[38, 42] == 2             # gap next to the clothing patch
    assert set(np.unique(labels)) == {0, 1, 2}
    assert (labels > 0).sum() == full.sum()


def test_masks_at_higher_resolution_are_resized(tmp_path):
    seq = _images_only(tmp_path)
    src = _mask_sources(tmp_path / "sam2", (64, 48), 4, scale=2)
    imp.import_masks(seq, **imp.find_mask_folders(src))
    report = validate(seq)
    assert report.ok, report.format_text()
    expected = label_map(64, 48, 1)
    assert (Sequence(seq).mask(1) != expected).mean() < 0.05


def test_masks_wrong_aspect_or_count_fail_and_leave_folder_alone(tmp_path):
    seq = make_sequence(tmp_path / "seq", frames=4)
    before = (seq / "masks" / "000000.png").read_bytes()
    src = _mask_sources(tmp_path / "sam2", (64, 64), 4)
    with pytest.raises(InputError, match="already exists"):
        imp.import_masks(seq, **imp.find_mask_folders(src))
    with pytest.raises(InputError, match="aspect ratio"):
        imp.import_masks(seq, **imp.find_mask_folders(src), overwrite=True)
    (src / "masks_body" / "00003.png").unlink()
    with pytest.raises(InputError, match="3 body masks"):
        imp.import_masks(seq, **imp.find_mask_folders(src), overwrite=True)
    assert (seq / "masks" / "000000.png").read_bytes() == before
    assert sorted(p.name for p in seq.iterdir() if p.name.startswith(".")) == []


def test_labels_import_checks_values(tmp_path):
    seq = _images_only(tmp_path, frames=2)
    src = tmp_path / "labels"
    write_png(src / "a.png", label_map(64, 48, 0))
    bad = label_map(64, 48, 1)
    bad[0, 0] = 7
    write_png(src / "b.png", bad)
    with pytest.raises(InputError, match="b.png"):
        imp.import_labels(seq, src)
    assert not (seq / "masks").exists()
    write_png(src / "b.png", label_map(64, 48, 1))
    imp.import_labels(seq, src)
    assert validate(seq).ok


def test_masks_picked_with_the_image_range(tmp_path):
    """SAM2 masks of the whole video match a --frames import without repeating the range."""
    video = write_video(tmp_path / "clip.avi", numbered_frames(9, 64, 48))
    seq = imp.import_video(video, tmp_path / "seq", frames=FrameRange(2, None, 3))
    src = _mask_sources(tmp_path / "sam2", (64, 48), 9)
    imp.import_masks(seq, **imp.find_mask_folders(src))
    expected = label_map(64, 48, 5)  # sequence frame 1 is video frame 5
    np.testing.assert_array_equal(Sequence(seq).mask(1), expected)


@pytest.mark.parametrize("mode", ["opencv", "opengl", "world"])
def test_normals_import_spaces(tmp_path, mode):
    seq = make_sequence(tmp_path / "seq", frames=2, normals=False)
    n_cam = sphere_normals(64, 48)
    K, T = Sequence(seq).camera(0)
    if mode == "opengl":
        stored = n_cam * np.array([1, -1, -1], np.float32)
    elif mode == "world":
        stored = (n_cam.reshape(-1, 3) @ T[:3, :3]).reshape(n_cam.shape).astype(np.float32)
    else:
        stored = n_cam
    src = tmp_path / "sapiens"
    for i in range(2):
        write_png(src / f"{i}.png", encode_normals_bgr(stored))
    imp.import_normals(seq, src, space="world" if mode == "world" else "camera",
                       axes="opengl" if mode == "opengl" else "opencv")
    got = load_sequence(seq).normals(1)
    assert np.abs(got - n_cam).max() < 0.02


def test_motion_import_sets_body_model_and_cuts_frames(tmp_path):
    seq = make_sequence(tmp_path / "seq", frames=3)
    (seq / "motion.npz").unlink()
    long = motion("smpl", 10)
    np.savez(tmp_path / "fit.npz", **long)
    with pytest.raises(InputError, match="10 motion frames"):
        imp.import_motion(seq, tmp_path / "fit.npz")
    imp.import_motion(seq, tmp_path / "fit.npz", frames=FrameRange(4, 7, 1))
    assert validate(seq).ok
    seq_obj = load_sequence(seq)
    assert seq_obj.body_model == "smpl"
    np.testing.assert_array_equal(seq_obj.motion["poses"], long["poses"][4:7])


def test_motion_import_refuses_object_arrays(tmp_path):
    seq = make_sequence(tmp_path / "seq", frames=3)
    np.savez(tmp_path / "evil.npz", body_model=np.array("smpl"),
             betas=np.array([object()], dtype=object))
    with pytest.raises(InputError, match="Python objects"):
        imp.import_motion(seq, tmp_path / "evil.npz", overwrite=True)


def test_failed_new_import_leaves_nothing_and_keeps_existing(tmp_path):
    src = tmp_path / "frames"
    write_png(src / "0.png", np.zeros((30, 40, 3), np.uint8))
    write_png(src / "1.png", np.zeros((31, 40, 3), np.uint8))  # size differs: fails late
    with pytest.raises(InputError, match="1.png"):
        imp.import_images(src, tmp_path / "seq")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames"]
    existing = make_sequence(tmp_path / "seq", frames=2)
    snapshot = {p.relative_to(existing): p.read_bytes() for p in existing.rglob("*")
                if p.is_file()}
    with pytest.raises(InputError, match="already exists"):
        imp.import_images(src, existing)
    with pytest.raises(InputError, match="1.png"):
        imp.import_images(src, existing, overwrite=True)
    after = {p.relative_to(existing): p.read_bytes() for p in existing.rglob("*") if p.is_file()}
    assert after == snapshot
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames", "seq"]


def test_scale_intrinsics_matches_opencv_pixel_centres():
    K = np.array([[100.0, 0, 49.5], [0, 100.0, 29.5], [0, 0, 1]])
    out = scale_intrinsics(K, (100, 60), (50, 30))
    # The image centre stays the image centre: (W' - 1) / 2.
    assert (out[0, 2], out[1, 2]) == (24.5, 14.5) and out[0, 0] == 50


def test_unreadable_sources_give_input_errors(tmp_path):
    (tmp_path / "fake.mp4").write_bytes(b"not a video at all")
    with pytest.raises(InputError, match="fake.mp4"):
        imp.import_video(tmp_path / "fake.mp4", tmp_path / "seq")
    src = tmp_path / "hdr"
    src.mkdir()
    ok, buf = cv2.imencode(".tiff", np.zeros((8, 8, 3), np.float32))
    (src / "0.tiff").write_bytes(buf.tobytes())
    with pytest.raises(InputError, match="0.tiff"):
        imp.import_images(src, tmp_path / "seq")
    assert not (tmp_path / "seq").exists()
