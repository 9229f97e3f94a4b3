"""`d3human eval` on a synthetic ground truth (written without rendering, to stay fast)."""

import json

import numpy as np
import pytest
import trimesh

from d3human_addon import cli
from d3human_addon.core.io.ply import read_mesh
from d3human_addon.core.geometry.normals import vertex_normals
from d3human_addon.core.io.ply import write_ply
from d3human_addon.core.synth.sequence import SynthConfig, prepare, write_ground_truth

SAMPLES = "20000"


@pytest.fixture(scope="module")
def gt_seq(tmp_path_factory):
    folder = tmp_path_factory.mktemp("gt") / "seq"
    write_ground_truth(folder, prepare(SynthConfig(frames=2, resolution=64, motion="walk")))
    return folder


def make_result(seq, folder, transform):
    """RESULT/frames/ holding the ground truth meshes moved by transform(verts, faces)."""
    (folder / "frames").mkdir(parents=True)
    for path in (seq / "ground_truth" / "frames").glob("*.ply"):
        verts, faces = read_mesh(path)
        write_ply(folder / "frames" / path.name, transform(verts, faces), faces)
    return folder


def run_eval(capsys, *args):
    code = cli.main(["eval", *map(str, args), "--samples", SAMPLES])
    out = capsys.readouterr()
    assert code == 0, out.err
    return json.loads(out.out)


def test_ground_truth_against_itself(gt_seq, tmp_path, capsys):
    result = make_result(gt_seq, tmp_path / "res", lambda v, f: v)
    report = run_eval(capsys, result, "--gt", gt_seq)
    for part in ("cloth", "body", "all"):
        assert report["cd_mm"][part] < 0.1
        assert report["normal_consistency"][part] > 0.999
        # The noisy body model is a real baseline: far from the ground truth.
        assert report["baseline_cd_mm"][part] > 5.0
    # The clothing baseline is the covered part of the body, not the whole body: a garment
    # over the torso is a few centimetres from it, not tens (head and limbs left out).
    assert report["baseline_cd_mm"]["cloth"] < 40.0
    assert report["frames"] == [0, 1]
    assert "per_frame" not in report


def test_offset_by_one_centimetre(gt_seq, tmp_path, capsys):
    """Each surface moved 1 cm along its normals scores 10 +/- 1 mm. Scored together ("all")
    it is less: the inflated body under the garment comes nearer the ground-truth garment."""
    result = make_result(gt_seq, tmp_path / "res", lambda v, f: v + 0.01 * vertex_normals(v, f))
    report = run_eval(capsys, result, "--gt", gt_seq, "--no-baseline")
    for part in ("cloth", "body"):
        assert abs(report["cd_mm"][part] - 10.0) < 1.0, report["cd_mm"]
    assert 5.0 < report["cd_mm"]["all"] < 10.0
    assert "baseline_cd_mm" not in report


def test_rigid_translation_and_align(gt_seq, tmp_path, capsys):
    """A rigid 1 cm shift of a closed surface scores about E|n . t| (not 10 mm: the surface
    slides along itself where it is parallel to the shift); --align removes it."""
    shift = np.array([0.01, 0.0, 0.0])
    result = make_result(gt_seq, tmp_path / "res", lambda v, f: v + shift)
    report = run_eval(capsys, result, "--gt", gt_seq, "--no-baseline", "--frames", "0")
    verts, faces = read_mesh(gt_seq / "ground_truth" / "frames" / "body_000000.ply")
    mesh = trimesh.Trimesh(verts, faces, process=False)
    predicted = 1000 * np.sum(np.abs(mesh.face_normals @ shift) * mesh.area_faces) / mesh.area
    assert abs(report["cd_mm"]["body"] - predicted) < 0.15 * predicted
    aligned = run_eval(capsys, result, "--gt", gt_seq, "--no-baseline", "--frames", "0", "--align")
    assert aligned["cd_mm"]["all"] < 0.5
    assert np.allclose(aligned["alignment"]["translation"], -shift, atol=1e-3)


def _camera_centre(seq):
    camera = json.loads((seq / "camera.json").read_text())
    world_to_camera = np.asarray(camera["world_to_camera"])
    return -world_to_camera[:3, :3].T @ world_to_camera[:3, 3]


def test_depth_align_removes_a_scale_about_the_camera_and_nothing_else(gt_seq, tmp_path,
                                                                       capsys):
    """Scaled by 1.02 about the camera centre (the same images, 2% farther and larger), the
    result scores centimetres unaligned and nothing with --align depth, which finds 1/1.02.
    A sideways shift, which the images do see, is left as it is."""
    centre = _camera_centre(gt_seq)
    farther = make_result(gt_seq, tmp_path / "far", lambda v, f: centre + 1.02 * (v - centre))
    plain = run_eval(capsys, farther, "--gt", gt_seq, "--no-baseline")
    aligned = run_eval(capsys, farther, "--gt", gt_seq, "--no-baseline", "--align", "depth")
    assert plain["cd_mm"]["all"] > 10.0
    assert aligned["cd_mm"]["all"] < 0.5
    assert aligned["aligned"] == "depth" and aligned["alignment"]["kind"] == "depth"
    assert abs(aligned["alignment"]["scale"] - 1 / 1.02) < 1e-3

    shift = np.array([0.01, 0.0, 0.0])
    shifted = make_result(gt_seq, tmp_path / "side", lambda v, f: v + shift)
    plain = run_eval(capsys, shifted, "--gt", gt_seq, "--no-baseline")
    aligned = run_eval(capsys, shifted, "--gt", gt_seq, "--no-baseline", "--align", "depth")
    assert plain["cd_mm"]["all"] > 2.0
    assert abs(aligned["cd_mm"]["all"] - plain["cd_mm"]["all"]) < 0.1 * plain["cd_mm"]["all"]


def test_frame_subsets_and_per_frame(gt_seq, tmp_path, capsys):
    result = make_result(gt_seq, tmp_path / "res", lambda v, f: v)
    report = run_eval(capsys, result, "--gt", gt_seq, "--no-baseline", "--frames", "1",
                      "--per-frame")
    assert report["frames"] == [1]
    assert [f["frame"] for f in report["per_frame"]] == [1]


def test_missing_result_frames_is_a_user_error(gt_seq, tmp_path, capsys):
    result = make_result(gt_seq, tmp_path / "res", lambda v, f: v)
    (result / "frames" / "cloth_000001.ply").unlink()
    assert cli.main(["eval", str(result), "--gt", str(gt_seq), "--no-baseline"]) == 1
    assert "cloth/body meshes for frame(s) [1]" in capsys.readouterr().err
    assert cli.main(["eval", str(result), "--gt", str(gt_seq), "--frames", "7"]) == 1
    assert "no ground truth for frame(s) [7]" in capsys.readouterr().err


def test_only_frames_folder_is_read(gt_seq, tmp_path, capsys):
    """A result folder holding nothing but frames/ can be scored."""
    result = make_result(gt_seq, tmp_path / "res", lambda v, f: v)
    assert sorted(p.name for p in result.iterdir()) == ["frames"]
    report = run_eval(capsys, result, "--gt", gt_seq, "--no-baseline", "--frames", "0:1")
    assert report["frames"] == [0]
