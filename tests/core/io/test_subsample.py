"""subsample_sequence: a frame subset of a sequence folder as a valid sequence folder."""

import json
import os

import numpy as np
import pytest

from d3human_addon.core.errors import InputError
from d3human_addon.core.io.ply import write_ply
from d3human_addon.core.io.sequence import load_sequence, validate
from d3human_addon.core.io.subsample import evenly_spaced_frames, subsample_sequence
from tests.core.io.io_testkit import camera, label_map, make_sequence, motion, write_png

FRAMES = 6


def _synthetic(root, frames=FRAMES):
    """A valid sequence whose every per-frame part differs between frames, with the
    ground truth, records and source-video files of a `d3human synth --inputs masks` one."""
    seq = make_sequence(root, frames=frames)
    K, T = camera()
    cams = []
    for i in range(frames):
        K_i, T_i = K.copy(), T.copy()
        K_i[0, 0] += i
        T_i[:3, 3] += [0.01 * i, 0.0, 0.1 * i]
        cams.append({"K": K_i.tolist(), "world_to_camera": T_i.tolist()})
    (seq / "camera.json").write_text(json.dumps({"frames": cams}))
    meta = json.loads((seq / "sequence.json").read_text())
    meta["import"] = {"source_frames": {"start": 0, "stop": frames, "step": 1}}
    (seq / "sequence.json").write_text(json.dumps(meta))
    gt = seq / "ground_truth"
    faces = np.array([[0, 1, 2]])
    for i in range(frames):
        write_png(gt / "masks" / f"{i:06d}.png", label_map(64, 48, i + 1))
        for part, offset in (("body", 0.0), ("cloth", 0.5)):
            write_ply(gt / "frames" / f"{part}_{i:06d}.ply", np.eye(3) * (i + 1) + offset, faces)
    write_ply(gt / "canonical_body.ply", np.eye(3), faces)
    write_ply(gt / "canonical_cloth.ply", np.eye(3) * 2, faces)
    np.savez(gt / "cloth_skin.npz", weights=np.ones((3, 4), np.float32))
    exact = motion("anny", frames)
    exact["pose"][:, 0, :3, 3] += 0.5  # unlike the input motion
    np.savez(gt / "motion.npz", **exact)
    (seq / "synth.json").write_text(json.dumps({"format": "d3human-synth", "version": 1,
                                                "config": {"frames": frames}}))
    (seq / "video.mp4").write_bytes(b"not read")
    (seq / "prepare_report.json").write_text("{}")
    return seq


def _bytes(path):
    return path.read_bytes()


def test_every_second_frame_matches_the_source(tmp_path):
    src = _synthetic(tmp_path / "src")
    out = tmp_path / "sub"
    record = subsample_sequence(src, out, step=2)

    assert record["frames"] == [0, 2, 4]
    assert record["left_out"] == ["prepare_report.json", "video.mp4"]
    assert validate(out).ok
    sub, full = load_sequence(out), load_sequence(src)
    assert len(sub) == 3
    K_sub, T_sub = sub.cameras()
    K_src, T_src = full.cameras()
    np.testing.assert_array_equal(K_sub, K_src[::2])
    np.testing.assert_array_equal(T_sub, T_src[::2])
    for k in range(3):
        for folder in ("images", "masks", "normals", "ground_truth/masks"):
            assert _bytes(out / folder / f"{k:06d}.png") == \
                _bytes(src / folder / f"{2 * k:06d}.png"), (folder, k)
        for part in ("body", "cloth"):
            name = "ground_truth/frames/{}_{:06d}.ply"
            assert _bytes(out / name.format(part, k)) == _bytes(src / name.format(part, 2 * k))
    assert sorted(os.listdir(out / "ground_truth" / "frames")) == [
        f"{p}_{k:06d}.ply" for p in ("body", "cloth") for k in range(3)]
    for name in ("motion.npz", "ground_truth/motion.npz"):
        a, b = np.load(out / name), np.load(src / name)
        np.testing.assert_array_equal(a["pose"], b["pose"][::2])
        assert a["pose"].dtype == b["pose"].dtype
        for key in ("phenotype", "bone_labels", "body_model"):
            np.testing.assert_array_equal(a[key], b[key])
    for name in ("canonical_body.ply", "canonical_cloth.ply", "cloth_skin.npz"):
        assert _bytes(out / "ground_truth" / name) == _bytes(src / "ground_truth" / name)
    assert not (out / "video.mp4").exists() and not (out / "prepare_report.json").exists()


def test_records_say_where_the_subset_came_from(tmp_path):
    src = _synthetic(tmp_path / "src")
    out = tmp_path / "sub"
    subsample_sequence(src, out, step=2)
    meta = json.loads((out / "sequence.json").read_text())
    assert (meta["frames"], meta["fps"]) == (3, 15.0)  # the same clip length in time
    subset = meta["import"]["subset"]
    assert subset["frames"] == [0, 2, 4] and subset["source"] == str(src.resolve())
    # The source's frame numbers are kept aside, not where importers would apply them.
    assert subset["source_import"] == {"source_frames": {"start": 0, "stop": 6, "step": 1}}
    assert set(meta["import"]) == {"subset"}
    synth = json.loads((out / "synth.json").read_text())
    assert synth["config"] == {"frames": FRAMES} and synth["subset"]["frames"] == [0, 2, 4]


def test_explicit_frames_smpl_static_camera(tmp_path):
    src = make_sequence(tmp_path / "src", frames=FRAMES, body_model="smpl", normals=False)
    out = tmp_path / "sub"
    record = subsample_sequence(src, out, frames=[1, 4, 5])
    assert record["frames"] == [1, 4, 5] and record["left_out"] == []
    assert validate(out).ok
    assert not (out / "normals").exists()
    assert _bytes(out / "camera.json") == _bytes(src / "camera.json")
    for k, old in enumerate([1, 4, 5]):
        assert _bytes(out / "images" / f"{k:06d}.png") == _bytes(src / "images" /
                                                                 f"{old:06d}.png")
    a, b = np.load(out / "motion.npz"), np.load(src / "motion.npz")
    np.testing.assert_array_equal(a["poses"], b["poses"][[1, 4, 5]])
    np.testing.assert_array_equal(a["trans"], b["trans"][[1, 4, 5]])
    np.testing.assert_array_equal(a["betas"], b["betas"])  # per sequence: copied
    assert str(a["gender"]) == "neutral"
    assert json.loads((out / "sequence.json").read_text())["fps"] == 15.0  # 30 / mean gap 2


def _nothing_written(tmp_path, name="sub"):
    return not any(p.name == name or p.name.startswith(f".{name}.") for p in tmp_path.iterdir())


@pytest.mark.parametrize("kwargs, reason", [
    ({"step": 0}, "step must be a whole number of 1 or more, got 0"),
    ({"step": -2}, "step must be a whole number of 1 or more, got -2"),
    ({"step": 1.5}, "step must be a whole number of 1 or more, got 1.5"),
    ({"step": True}, "step must be a whole number of 1 or more, got True"),
    ({"frames": [0, FRAMES]}, f"frame {FRAMES} is out of range 0..{FRAMES - 1} ({FRAMES} frames)"),
    ({"frames": [-1, 2]}, "frame -1 is out of range"),
    ({"frames": [2, 2]}, "frames must be strictly increasing (2 then 2)"),
    ({"frames": [3, 1]}, "frames must be strictly increasing (3 then 1)"),
    ({"frames": []}, "no frames chosen"),
    ({"frames": ["1"]}, "frame '1' is not a frame index"),
    ({}, "give either a step or a list of frames"),
    ({"step": 2, "frames": [0]}, "give either a step or a list of frames"),
])
def test_bad_selection_names_the_folder(tmp_path, kwargs, reason):
    src = _synthetic(tmp_path / "src")
    with pytest.raises(InputError) as info:
        subsample_sequence(src, tmp_path / "sub", **kwargs)
    assert str(info.value).startswith(f"{src}: ")
    assert reason in str(info.value)
    assert _nothing_written(tmp_path)


def test_invalid_source_is_refused(tmp_path):
    src = _synthetic(tmp_path / "src")
    (src / "masks" / "000003.png").unlink()
    with pytest.raises(InputError) as info:
        subsample_sequence(src, tmp_path / "sub", step=2)
    assert str(info.value).startswith(f"{src} is not a valid sequence folder")
    assert "masks" in str(info.value)
    assert _nothing_written(tmp_path)


def test_missing_ground_truth_mesh_leaves_nothing(tmp_path):
    src = _synthetic(tmp_path / "src")
    missing = src / "ground_truth" / "frames" / "cloth_000004.ply"
    missing.unlink()
    with pytest.raises(InputError) as info:
        subsample_sequence(src, tmp_path / "sub", step=2)
    assert str(info.value) == f"{missing}: ground-truth mesh not found"
    assert _nothing_written(tmp_path)
    subsample_sequence(src, tmp_path / "sub", frames=[0, 1, 3])  # frame 4 not needed


def test_existing_out_and_out_inside_source(tmp_path):
    src = _synthetic(tmp_path / "src")
    out = tmp_path / "sub"
    subsample_sequence(src, out, step=3)
    with pytest.raises(InputError, match=f"^{out}: already exists; pass --overwrite"):
        subsample_sequence(src, out, step=2)
    assert json.loads((out / "sequence.json").read_text())["frames"] == 2
    subsample_sequence(src, out, step=2, overwrite=True)
    assert json.loads((out / "sequence.json").read_text())["frames"] == 3
    for target in (src, src / "images" / "sub"):
        with pytest.raises(InputError, match="must be written outside the source"):
            subsample_sequence(src, target, step=2, overwrite=True)
    assert validate(src).ok and len(os.listdir(src / "images")) == FRAMES


def test_evenly_spaced_frames():
    assert evenly_spaced_frames(96, 24) == list(range(0, 96, 4))
    assert evenly_spaced_frames(240, 24) == list(range(0, 240, 10))
    some = evenly_spaced_frames(240, 96)
    assert len(some) == 96 and some[0] == 0 and some[-1] < 240
    assert all(b - a in (2, 3) for a, b in zip(some, some[1:]))
    assert evenly_spaced_frames(5, 5) == [0, 1, 2, 3, 4]
    for count in (0, 6):
        with pytest.raises(InputError, match=f"cannot take {count} evenly spaced frames of 5"):
            evenly_spaced_frames(5, count)
