"""`prepare` on a CI-sized synthetic clip: a valid folder, and accuracy a broken stage misses.

Bounds at this size (8 frames, 256 px, the synth's mp4v video): person IoU >= 0.90 (the
full-size bar of 0.95 is met at 512 px; at 256 px the codec's blur of the one-pixel edge
costs 2-4 points, bench/prepare.py), clothing IoU >= 0.80, mean joint error after
one similarity <= 40 mm.
"""

import json

import numpy as np
import pytest

from d3human_addon.core.body import load_body_model, load_motion
from d3human_addon.core.io.sequence import load_sequence, validate
from d3human_addon.core.prepare.report import REPORT_NAME
from d3human_addon.core.prepare.scoring import score

from .conftest import CLIP_FRAMES


@pytest.fixture(scope="module")
def scores(prepared, synth_clip):
    return score(prepared[0], synth_clip)


def test_folder_validates_and_loads(prepared):
    out, report, seconds = prepared
    result = validate(out)
    assert result.ok, result.to_dict()
    seq = load_sequence(out)
    assert len(seq) == CLIP_FRAMES
    assert seq[0].mask.max() == 2 and (seq[0].mask == 1).any()
    meta = json.loads((out / "sequence.json").read_text())
    assert meta["body_model"] == "anny"
    assert meta["import"]["camera"] == {"kind": "assumed-fov", "fov_deg": 60.0}
    assert seconds < 240, f"prepare took {seconds:.0f} s for {CLIP_FRAMES} frames"


def test_motion_fits_the_body_backend(prepared):
    body = load_body_model("anny")
    motion = load_motion(prepared[0] / "motion.npz")
    body.check_motion(motion)
    assert motion["pose"].shape == (CLIP_FRAMES, 104, 4, 4)
    assert np.all((motion["phenotype"] > 0) & (motion["phenotype"] < 1))


def test_report_and_previews(prepared):
    out, report, _ = prepared
    on_disk = json.loads((out / REPORT_NAME).read_text())
    assert on_disk["summary"] == report["summary"]
    assert report["summary"]["frames_out"] == CLIP_FRAMES
    for frame in report["frames"]:
        assert frame["detected"] and frame["frame"] is not None
        assert frame["landmark_confidence"] > 0.5
        assert frame["reprojection_error"] < 0.05
        assert frame["silhouette_iou"] > 0.5
        assert frame["flags"] == []
    for i in range(CLIP_FRAMES):
        assert (out / "previews" / f"{i:06d}.png").is_file()
    assert (out / "previews" / "contact_sheet.png").is_file()


def test_masks_match_the_truth(scores):
    assert scores["person_iou"] >= 0.90, scores
    assert scores["cloth_iou"] >= 0.80, scores


def test_joints_match_the_truth(scores):
    assert scores["joint_error_mm"] <= 40.0, scores
