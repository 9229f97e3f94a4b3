"""validate(): a valid folder passes; each single defect fails naming its file."""

import json
import time

import numpy as np
import pytest

from d3human_addon.core.io.sequence import validate
from tests.core.io.io_testkit import FRAMES, HEIGHT, WIDTH, camera, make_sequence, motion, write_png


@pytest.fixture(scope="module")
def valid_template(tmp_path_factory):
    return make_sequence(tmp_path_factory.mktemp("valid") / "seq")


@pytest.fixture
def seq(valid_template, tmp_path):
    import shutil
    return shutil.copytree(valid_template, tmp_path / "seq")


@pytest.mark.parametrize("body_model", ["anny", "smpl", "smplx"])
@pytest.mark.parametrize("per_frame_camera", [False, True])
def test_valid_folder_passes(tmp_path, body_model, per_frame_camera):
    root = make_sequence(tmp_path / "seq", body_model=body_model,
                         per_frame_camera=per_frame_camera)
    report = validate(root)
    assert report.ok, report.format_text()
    assert report.warnings == []
    assert (report.frames, report.width, report.height) == (FRAMES, WIDTH, HEIGHT)
    assert report.body_model == body_model and report.has_normals


def test_normals_are_optional(tmp_path):
    report = validate(make_sequence(tmp_path / "seq", normals=False))
    assert report.ok and not report.has_normals


# --- defects: each mutates a valid copy in exactly one way ----------------------------------

def _json(root, name, **changes):
    path = root / name
    obj = json.loads(path.read_text())
    obj.update(changes)
    path.write_text(json.dumps(obj))


def _camera(root, K=None, T=None):
    K0, T0 = camera()
    K = K0 if K is None else K
    T = T0 if T is None else T
    (root / "camera.json").write_text(json.dumps({"K": K.tolist(),
                                                  "world_to_camera": T.tolist()}))


def _motion(root, body_model="anny", **changes):
    arrays = motion(body_model, FRAMES)
    arrays.update(changes)
    for key in [k for k, v in changes.items() if v is None]:
        del arrays[key]
    np.savez(root / "motion.npz", **arrays)


def _scaled_K(entries):
    K, _ = camera()
    for (i, j), value in entries.items():
        K[i, j] = value
    return K


def _T_with(fn):
    _, T = camera()
    return fn(T.copy())


def _mask(root, index, labels):
    write_png(root / "masks" / f"{index:06d}.png", labels)


def _pose_scaled():
    arrays = motion("anny", FRAMES)
    arrays["pose"][2, 7, :3, :3] *= 1.5
    return arrays["pose"]


def _smpl(root, **changes):
    _json(root, "sequence.json", body_model="smpl")
    _motion(root, "smpl", **changes)


def _smplx(root, **changes):
    _json(root, "sequence.json", body_model="smplx")
    _motion(root, "smplx", **changes)


DEFECTS = {
    # folder structure and counts
    "mask count differs": (lambda r: (r / "masks" / "000005.png").unlink(),
                           "masks/", "holds 5 frames"),
    "normals count differs": (lambda r: (r / "normals" / "000005.png").unlink(),
                              "normals/", "holds 5 frames"),
    "frame count vs json": (lambda r: _json(r, "sequence.json", frames=7),
                            "images/", "sequence.json has 7"),
    "gap in numbering": (lambda r: (r / "images" / "000002.png").rename(
        r / "images" / "000006.png"), "images/000002.png", "gap"),
    "masks folder missing": (lambda r: __import__("shutil").rmtree(r / "masks"),
                             "masks/", "folder missing"),
    # sequence.json
    "sequence.json missing": (lambda r: (r / "sequence.json").unlink(),
                              "sequence.json", "not found"),
    "sequence.json not json": (lambda r: (r / "sequence.json").write_text("{"),
                               "sequence.json", "not valid JSON"),
    "wrong format": (lambda r: _json(r, "sequence.json", format="other"),
                     "sequence.json", "'format'"),
    "wrong version": (lambda r: _json(r, "sequence.json", version=2),
                      "sequence.json", "'version'"),
    "bad fps": (lambda r: _json(r, "sequence.json", fps=0), "sequence.json", "'fps'"),
    "bad body model": (lambda r: _json(r, "sequence.json", body_model="mano"),
                       "sequence.json", "'body_model'"),
    # images
    "image size": (lambda r: write_png(r / "images" / "000003.png",
                                       np.zeros((HEIGHT, WIDTH + 2, 3), np.uint8)),
                   "images/000003.png", f"is {WIDTH + 2}x{HEIGHT}"),
    "json size vs images": (lambda r: _json(r, "sequence.json", width=WIDTH * 2),
                            "images/000000.png", "sequence.json says"),
    "image truncated": (lambda r: (r / "images" / "000001.png").write_bytes(
        (r / "images" / "000001.png").read_bytes()[:40]), "images/000001.png", "decode"),
    # masks
    "label value 3": (lambda r: _mask(r, 1, np.full((HEIGHT, WIDTH), 3, np.uint8)),
                      "masks/000001.png", "label values 3"),
    "binary 255 mask": (lambda r: _mask(r, 2, np.full((HEIGHT, WIDTH), 255, np.uint8)),
                        "masks/000002.png", "--kind masks"),
    "empty person": (lambda r: _mask(r, 4, np.zeros((HEIGHT, WIDTH), np.uint8)),
                     "masks/000004.png", "person mask is empty"),
    "mask with 3 channels": (lambda r: _mask(r, 0, np.ones((HEIGHT, WIDTH, 3), np.uint8)),
                             "masks/000000.png", "single-channel"),
    "mask size": (lambda r: _mask(r, 3, np.ones((HEIGHT - 1, WIDTH), np.uint8)),
                  "masks/000003.png", "sequence.json says"),
    # normals
    "normals not unit": (lambda r: write_png(r / "normals" / "000002.png",
                                             np.full((HEIGHT, WIDTH, 3), 140, np.uint8)),
                         "normals/000002.png", "unit normals"),
    "normals grey": (lambda r: write_png(r / "normals" / "000001.png",
                                         np.full((HEIGHT, WIDTH), 128, np.uint8)),
                     "normals/000001.png", "RGB image"),
    # camera
    "camera.json missing": (lambda r: (r / "camera.json").unlink(), "camera.json", "not found"),
    "K negative focal": (lambda r: _camera(r, K=_scaled_K({(0, 0): 0})), "camera.json", "focal"),
    "K principal point": (lambda r: _camera(r, K=_scaled_K({(1, 2): HEIGHT + 5.0})),
                          "camera.json", "principal point"),
    "K last row": (lambda r: _camera(r, K=_scaled_K({(2, 2): 2.0})), "camera.json", "form"),
    "K wrong shape": (lambda r: (r / "camera.json").write_text(json.dumps(
        {"K": [[1, 0], [0, 1]], "world_to_camera": np.eye(4).tolist()})), "camera.json", "shape"),
    "w2c scaled": (lambda r: _camera(r, T=_T_with(lambda T: np.diag([2, 2, 2, 1.0]) @ T)),
                   "camera.json", "orthonormal"),
    "w2c reflection": (lambda r: _camera(r, T=_T_with(lambda T: np.diag([1, 1, -1, 1.0]) @ T)),
                       "camera.json", "reflection"),
    "w2c last row": (lambda r: _camera(r, T=_T_with(lambda T: T + np.eye(4)[3] * 0.5)),
                     "camera.json", "last row"),
    "camera frames count": (lambda r: (r / "camera.json").write_text(json.dumps({"frames": [
        {"K": camera()[0].tolist(), "world_to_camera": camera()[1].tolist()}] * 4})),
        "camera.json", "4 cameras"),
    # motion
    "motion missing": (lambda r: (r / "motion.npz").unlink(), "motion.npz", "missing"),
    "motion key missing": (lambda r: _motion(r, pose=None), "motion.npz", "'pose'"),
    "motion wrong N": (lambda r: _motion(r, pose=np.tile(np.eye(4, dtype=np.float32),
                                                         (FRAMES - 1, 104, 1, 1))),
                       "motion.npz", "shape"),
    "anny pose not rigid": (lambda r: _motion(r, pose=_pose_scaled()),
                            "motion.npz", "frame 2, bone 7"),
    "phenotype range": (lambda r: _motion(r, phenotype=np.full(6, 1.5, np.float32)),
                        "motion.npz", "[0, 1]"),
    "bone labels shape": (lambda r: _motion(r, bone_labels=np.array(["a"] * 52)),
                          "motion.npz", "'bone_labels'"),
    "motion NaN": (lambda r: _motion(r, phenotype=np.full(6, np.nan, np.float32)),
                   "motion.npz", "non-finite"),
    "motion object array": (lambda r: _motion(r, phenotype=np.array([{"a": 1}], dtype=object)),
                            "motion.npz", "Python objects"),
    "motion not npz": (lambda r: (r / "motion.npz").write_bytes(b"garbage"),
                       "motion.npz", "not a readable .npz"),
    "body model mismatch": (lambda r: _json(r, "sequence.json", body_model="smpl"),
                            "motion.npz", "sequence.json says 'smpl'"),
    "smpl poses shape": (lambda r: _smpl(r, poses=np.zeros((FRAMES, 69), np.float32)),
                         "motion.npz", "'poses'"),
    "smpl bad gender": (lambda r: _smpl(r, gender=np.array("robot")), "motion.npz", "gender"),
    "smplx expression missing": (lambda r: _smplx(r, expression=None),
                                 "motion.npz", "'expression'"),
    "smplx hand shape": (lambda r: _smplx(r, left_hand_pose=np.zeros((FRAMES, 12), np.float32)),
                         "motion.npz", "'left_hand_pose'"),
    "smplx betas 2d": (lambda r: _smplx(r, betas=np.zeros((1, 10), np.float32)),
                       "motion.npz", "'betas'"),
}


@pytest.mark.parametrize("name", list(DEFECTS))
def test_single_defect_fails_naming_the_file(seq, name):
    mutate, file, text = DEFECTS[name]
    mutate(seq)
    report = validate(seq)
    assert not report.ok
    hits = [p for p in report.errors if p.file == file and text in p.message]
    assert hits, f"no error for {file} containing {text!r}:\n{report.format_text()}"
    assert file in str(hits[0])


def test_all_problems_are_listed_not_just_the_first(seq):
    DEFECTS["label value 3"][0](seq)
    DEFECTS["empty person"][0](seq)
    DEFECTS["K negative focal"][0](seq)
    DEFECTS["motion key missing"][0](seq)
    files = {p.file for p in validate(seq).errors}
    assert {"masks/000001.png", "masks/000004.png", "camera.json", "motion.npz"} <= files


def test_stray_files_are_warnings(seq):
    (seq / "images" / "notes.txt").write_text("hi")
    report = validate(seq)
    assert report.ok
    assert [p.file for p in report.warnings] == ["images/notes.txt"]


def test_missing_folder_and_file_instead_of_folder(tmp_path):
    assert validate(tmp_path / "nope").errors[0].message == "folder not found"
    (tmp_path / "file").write_text("x")
    assert not validate(tmp_path / "file").ok


def test_validator_is_fast(tmp_path):
    root = make_sequence(tmp_path / "seq", frames=24, width=256, height=256)
    start = time.perf_counter()
    report = validate(root)
    elapsed = time.perf_counter() - start
    assert report.ok, report.format_text()
    assert elapsed < 2.0, f"validate took {elapsed:.2f} s for 24 frames at 256 px"


def test_far_frame_number_is_one_gap_problem(seq):
    (seq / "images" / "000005.png").rename(seq / "images" / "999999.png")
    gaps = [p for p in validate(seq).errors if "gap" in p.message]
    assert len(gaps) == 1 and gaps[0].file == "images/000005.png"
    assert "999998.png" in gaps[0].message


def test_sizes_measured_from_first_image_without_sequence_json(seq):
    (seq / "sequence.json").unlink()
    write_png(seq / "masks" / "000002.png", np.ones((HEIGHT, WIDTH + 1), np.uint8))
    problems = [p for p in validate(seq).errors if p.file == "masks/000002.png"]
    assert problems and "images/000000.png is" in problems[0].message
