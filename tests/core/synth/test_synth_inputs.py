"""`d3human synth --inputs exact|masks|prepared` (core/synth/inputs.py).

One exact and one `--inputs masks` sequence of the same recipe (6 frames, 128 px: the
smallest size at which prepare's labels hold, docs/prepare.md) through the command line;
`prepared` at the function level on a copy of the exact one, with a short body fit
(the plumbing, not prepare's accuracy, which tests/core/prepare measures), so the module
runs prepare twice instead of at full length twice.

Bound measured here (shared 2-core machine): person IoU of prepare's labels against the
exact pass 0.88 mean, 0.86 worst frame, clothing IoU 0.89; asserted > 0.8 / 0.75 / 0.75.
"""

import json
import shutil

import numpy as np
import pytest

from d3human_addon import cli
from d3human_addon.core.errors import ConfigError, InputError
from d3human_addon.core.io import layout as L
from d3human_addon.core.io.sequence import validate
from d3human_addon.core.synth.inputs import GT_MASKS, mask_agreement, replace_inputs
from d3human_addon.core.synth.sequence import SynthConfig

FRAMES = 6
RESOLUTION = 128
RECIPE = ["--frames", str(FRAMES), "--resolution", str(RESOLUTION), "--garment",
          "tshirt-shorts", "--motion", "turn", "--seed", "0"]


def _mediapipe_or_skip():
    from d3human_addon.core.prepare.mediapipe_runtime import load_solutions

    try:
        load_solutions()
    except ConfigError as exc:
        pytest.skip(f"MediaPipe unavailable: {exc}")


def _synth(folder, *extra):
    assert cli.main(["synth", str(folder), *RECIPE, *extra]) == 0
    return folder


def _labels(folder):
    return [L.read_image(folder / L.frame_name(i)) for i in range(FRAMES)]


@pytest.fixture(scope="module")
def exact_seq(tmp_path_factory):
    pytest.importorskip("bpy")
    return _synth(tmp_path_factory.mktemp("inputs") / "exact")


@pytest.fixture(scope="module")
def masks_seq(tmp_path_factory):
    pytest.importorskip("bpy")
    _mediapipe_or_skip()
    return _synth(tmp_path_factory.mktemp("inputs") / "masks", "--inputs", "masks")


def test_unknown_inputs_is_an_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["synth", str(tmp_path / "seq"), "--inputs", "sam2"])
    assert exit_info.value.code == 2
    assert "--inputs" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="inputs 'sam2'"):
        SynthConfig(inputs="sam2").check()
    with pytest.raises(InputError, match="choose one of exact, masks, prepared"):
        replace_inputs(tmp_path, "sam2")
    assert not (tmp_path / "seq").exists()


def test_exact_keeps_the_render_passes(exact_seq):
    assert sorted(p.name for p in (exact_seq / L.NORMALS).iterdir())[-1] == \
        L.frame_name(FRAMES - 1)
    assert not (exact_seq / GT_MASKS).exists()
    assert not (exact_seq / "prepare_report.json").exists()
    info = json.loads((exact_seq / "synth.json").read_text())
    assert info["config"]["inputs"] == "exact" and "inputs" not in info
    assert "import" not in json.loads((exact_seq / L.SEQUENCE_JSON).read_text())


def test_masks_come_from_prepare_and_agree(masks_seq, exact_seq):
    assert not (masks_seq / L.NORMALS).exists()
    report = validate(masks_seq)
    assert report.ok, report.to_dict()
    assert not report.has_normals
    # The exact pass is kept for evaluation; everything else but masks/ is the exact run's.
    exact = _labels(exact_seq / L.MASKS)
    assert all(np.array_equal(a, b) for a, b in zip(_labels(masks_seq / GT_MASKS), exact))
    for name in ("camera.json", "motion.npz", "video.mp4"):
        assert (masks_seq / name).read_bytes() == (exact_seq / name).read_bytes(), name
    estimated = _labels(masks_seq / L.MASKS)
    assert all(m.shape == (RESOLUTION, RESOLUTION) for m in estimated)
    assert all(set(np.unique(m)) <= {0, 1, 2} and (m == 2).any() for m in estimated)
    assert sum(int((a != b).sum()) for a, b in zip(estimated, exact)) > 0.01 * exact[0].size

    info = json.loads((masks_seq / "synth.json").read_text())
    assert info["config"]["inputs"] == "masks"
    agreement = info["inputs"]["agreement"]
    assert agreement == mask_agreement(masks_seq / L.MASKS, masks_seq / GT_MASKS)
    assert agreement["person_iou"] > 0.8, agreement
    assert agreement["min_person_iou"] > 0.75, agreement
    assert agreement["cloth_iou"] > 0.75, agreement
    assert max(agreement["per_frame_person_iou"]) < 0.99, "masks equal the exact pass"
    meta = json.loads((masks_seq / L.SEQUENCE_JSON).read_text())
    assert meta["import"]["masks"]["kind"] == "prepare-parsing"
    assert (masks_seq / "prepare_report.json").is_file()
    assert not any(p.name.startswith(".") for p in masks_seq.iterdir())


def test_prepared_takes_everything_from_the_video(exact_seq, tmp_path):
    _mediapipe_or_skip()
    from d3human_addon.core.body import load_motion
    from d3human_addon.core.prepare import FitSettings, PrepareSettings

    seq = tmp_path / "seq"
    shutil.copytree(exact_seq, seq)
    short_fit = FitSettings(global_steps=20, pose_steps=40, silhouette_steps=10)
    record = replace_inputs(seq, "prepared", PrepareSettings(resolution=RESOLUTION,
                                                             previews=False, fit=short_fit))
    assert record["kind"] == "prepared"
    assert json.loads((seq / "synth.json").read_text())["inputs"] == record
    report = validate(seq)
    assert report.ok, report.to_dict()
    assert not (seq / L.NORMALS).exists()
    meta = json.loads((seq / L.SEQUENCE_JSON).read_text())
    assert (meta["frames"], meta["width"], meta["height"]) == (FRAMES, RESOLUTION, RESOLUTION)
    assert meta["import"]["camera"]["kind"] == "assumed-fov"
    assert meta["import"]["motion"]["kind"] == "prepare-fit"
    # prepare's world: its own camera and fit, not the synthetic ones (eval --align).
    for name in ("camera.json", "motion.npz"):
        assert (seq / name).read_bytes() != (exact_seq / name).read_bytes(), name
    assert load_motion(seq / "motion.npz")["pose"].shape == (FRAMES, 104, 4, 4)
    # images/ are the video's decoded frames; the ground truth is untouched.
    for i in range(FRAMES):
        ours = L.read_image(seq / L.IMAGES / L.frame_name(i))
        assert ours.shape[:2] == (RESOLUTION, RESOLUTION)
    assert all(np.array_equal(a, b) for a, b in zip(_labels(seq / GT_MASKS),
                                                    _labels(exact_seq / L.MASKS)))
    for name in ("motion.npz", "frames/body_000000.ply", "canonical_cloth.ply"):
        assert (seq / "ground_truth" / name).read_bytes() == \
            (exact_seq / "ground_truth" / name).read_bytes(), name
    assert record["agreement"]["person_iou"] > 0.75, record


def test_a_person_prepare_cannot_find_is_named(exact_seq, tmp_path):
    _mediapipe_or_skip()
    import cv2

    seq = tmp_path / "seq"
    shutil.copytree(exact_seq, seq)
    # A video of the background only: prepare finds nobody, nothing is replaced.
    capture = cv2.VideoCapture(str(seq / "video.mp4"))
    ok, frame = capture.read()
    capture.release()
    assert ok
    writer = cv2.VideoWriter(str(seq / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0,
                             (RESOLUTION, RESOLUTION))
    for _ in range(3):
        writer.write(np.full_like(frame, frame[0, 0]))
    writer.release()
    with pytest.raises(InputError, match=r"synth --inputs masks: .*no person found"):
        replace_inputs(seq, "masks")
    assert (seq / L.NORMALS).is_dir() and not (seq / GT_MASKS).exists()
    assert not any(p.name.startswith(".") for p in seq.iterdir())
