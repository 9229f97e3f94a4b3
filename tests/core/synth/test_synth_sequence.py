"""`d3human synth` end to end at 64 px: a valid sequence whose pixels agree with its meshes.

The masks and normals come from Cycles (scene/render_synth.py); they are checked against our
own rasterizer (core.render) projecting the ground-truth meshes with camera.json, which
also checks the OpenCV -> Blender camera conversion to the half pixel.
"""

import json
import time

import cv2
import numpy as np
import pytest
import torch

from d3human_addon import cli
from d3human_addon.core.body import load_body_model, load_motion
from d3human_addon.core.io.ply import read_mesh
from d3human_addon.core.io.sequence import load_sequence, validate
from d3human_addon.core.render.camera import Camera
from d3human_addon.core.render.shading import rasterize_mesh, render_face_labels, render_normals
from d3human_addon.core.synth.meshops import boundary_loops

pytest.importorskip("bpy")

FRAMES = 4


@pytest.fixture(scope="module")
def synth_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("synth") / "seq"
    start = time.perf_counter()
    code = cli.main(["synth", str(folder), "--frames", str(FRAMES), "--resolution", "64",
                     "--garment", "tshirt-shorts", "--motion", "turn", "--seed", "1"])
    return folder, code, time.perf_counter() - start


def test_finishes_quickly_and_validates(synth_run):
    folder, code, seconds = synth_run
    assert code == 0
    assert seconds < 120, f"synth took {seconds:.0f} s"
    report = validate(folder)
    assert report.ok, report
    assert report.has_normals
    for i in range(FRAMES):
        for part in ("body", "cloth"):
            assert (folder / "ground_truth" / "frames" / f"{part}_{i:06d}.ply").is_file()
    for name in ("canonical_body.ply", "canonical_cloth.ply", "motion.npz", "cloth_skin.npz"):
        assert (folder / "ground_truth" / name).is_file()
    info = json.loads((folder / "synth.json").read_text())
    assert info["config"]["garment"] == "tshirt-shorts"
    # The pieces are runs of canonical_cloth.ply's vertices, each with its cloth kind.
    pieces = info["stats"]["pieces"]
    assert [(p["name"], p["cloth_kind"]) for p in pieces] == [("tshirt", "shirt"),
                                                               ("shorts", "shorts")]
    cloth, _ = read_mesh(folder / "ground_truth" / "canonical_cloth.ply")
    assert sum(p["vertices"] for p in pieces) == len(cloth)


def test_video_holds_every_frame(synth_run):
    folder, _, _ = synth_run
    capture = cv2.VideoCapture(str(folder / "video.mp4"))
    count = 0
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        assert frame.shape == (64, 64, 3)
        count += 1
    capture.release()
    assert count == FRAMES


def ground_truth_views(folder, seq, index):
    K, world_to_camera = seq.camera(index)
    camera = Camera(torch.from_numpy(K), torch.from_numpy(world_to_camera), seq.width, seq.height)
    body_v, body_f = read_mesh(folder / "ground_truth" / "frames" / f"body_{index:06d}.ply")
    cloth_v, cloth_f = read_mesh(folder / "ground_truth" / "frames" / f"cloth_{index:06d}.ply")
    verts = torch.from_numpy(np.concatenate([body_v, cloth_v]))
    faces = torch.from_numpy(np.concatenate([body_f, cloth_f + len(body_v)]))
    frags = rasterize_mesh(camera, verts, faces)
    face_labels = torch.cat([torch.ones(len(body_f)), torch.full((len(cloth_f),), 2.0)]).long()
    labels = render_face_labels(frags, face_labels)[0].numpy()
    normals = render_normals(frags, camera, verts)[0].numpy()
    return labels, normals


def test_masks_agree_with_reprojected_ground_truth(synth_run):
    folder, _, _ = synth_run
    seq = load_sequence(folder)
    for index in range(FRAMES):
        labels, _ = ground_truth_views(folder, seq, index)
        mask = seq.mask(index)
        assert set(np.unique(mask)) <= {0, 1, 2}
        for label in (1, 2):
            inter = np.sum((labels == label) & (mask == label))
            union = np.sum((labels == label) | (mask == label))
            assert union > 20
            assert inter / union >= 0.95, f"frame {index} label {label}: IoU {inter / union:.3f}"


def test_normals_agree_with_reprojected_ground_truth(synth_run):
    folder, _, _ = synth_run
    seq = load_sequence(folder)
    for index in range(FRAMES):
        labels, normals = ground_truth_views(folder, seq, index)
        decoded = seq.normals(index)
        both = (labels > 0) & (np.linalg.norm(decoded, axis=-1) > 0.5)
        assert both.sum() > 100
        assert not np.any(np.linalg.norm(decoded[seq.mask(index) == 0], axis=-1) > 0)
        cos = np.clip(np.sum(normals[both] * decoded[both], axis=-1), -1, 1)
        assert np.median(np.degrees(np.arccos(cos))) < 3.0


def test_motion_files_and_posed_meshes_agree(synth_run):
    folder, _, _ = synth_run
    body = load_body_model("anny")
    exact = load_motion(folder / "ground_truth" / "motion.npz")
    noisy = load_motion(folder / "motion.npz")
    params = body.params_from_motion(exact)
    with torch.no_grad():
        posed = body.forward(**params).verts.numpy()
    for i in range(FRAMES):
        verts, _ = read_mesh(folder / "ground_truth" / "frames" / f"body_{i:06d}.ply")
        assert np.abs(verts - posed[i]).max() < 1e-4
    # The top-level motion is an estimate: a few degrees and about a centimetre off.
    assert not np.allclose(noisy["pose"], exact["pose"])
    root_error = np.linalg.norm(noisy["pose"][:, 0, :3, 3] - exact["pose"][:, 0, :3, 3], axis=1)
    assert 0.001 < root_error.mean() < 0.05
    assert np.abs(noisy["phenotype"] - exact["phenotype"]).max() < 0.15


def test_cloth_is_open_and_outside_the_body(synth_run):
    from d3human_addon.core.geometry.proximity import MeshProximity

    folder, _, _ = synth_run
    cloth_v, cloth_f = read_mesh(folder / "ground_truth" / "canonical_cloth.ply")
    assert boundary_loops(cloth_f) == 7  # shirt: neck, 2 sleeves, hem; shorts: waist, 2 legs
    for i in range(FRAMES):
        body_v, body_f = read_mesh(folder / "ground_truth" / "frames" / f"body_{i:06d}.ply")
        cloth_v, _ = read_mesh(folder / "ground_truth" / "frames" / f"cloth_{i:06d}.ply")
        signed, _, _ = MeshProximity(body_v, body_f).signed_distance(cloth_v)
        assert signed.min() > 0.002


def test_user_errors_exit_with_one(synth_run, tmp_path, capsys):
    folder, _, _ = synth_run
    assert cli.main(["synth", str(folder), "--frames", "2"]) == 1
    assert "already exists" in capsys.readouterr().err
    assert cli.main(["synth", str(tmp_path / "x"), "--phenotype", "size=3"]) == 1
    assert "unknown key 'size'" in capsys.readouterr().err
    assert cli.main(["synth", str(tmp_path / "x"), "--frames", "0"]) == 1
    assert "frames must be in 1..10000" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_varied_appearance_changes_pixels_not_geometry(synth_run, tmp_path):
    """The same seed under --appearance varied: masks and meshes unchanged (the look is
    drawn from its own stream), a patterned backdrop behind the person where the plain
    look has one flat grey, and every draw recorded in synth.json."""
    plain, _, _ = synth_run
    varied = tmp_path / "varied"
    assert cli.main(["synth", str(varied), "--frames", str(FRAMES), "--resolution", "64",
                     "--garment", "tshirt-shorts", "--motion", "turn", "--seed", "1",
                     "--appearance", "varied"]) == 0
    for i in range(FRAMES):
        name = f"{i:06d}.png"
        assert np.array_equal(cv2.imread(str(plain / "masks" / name), cv2.IMREAD_UNCHANGED),
                              cv2.imread(str(varied / "masks" / name), cv2.IMREAD_UNCHANGED))
        gt = f"ground_truth/frames/cloth_{i:06d}.ply"
        assert np.array_equal(read_mesh(plain / gt)[0], read_mesh(varied / gt)[0])
    person = cv2.imread(str(plain / "masks" / "000000.png"), cv2.IMREAD_UNCHANGED) > 0
    # Away from the antialiased silhouette; what is left in the plain look is Cycles' noise.
    mask = cv2.dilate(person.astype(np.uint8), np.ones((5, 5), np.uint8)) == 0
    spread = {}
    for name, folder in (("plain", plain), ("varied", varied)):
        image = cv2.imread(str(folder / "images" / "000000.png")).astype(np.float64)
        spread[name] = float(image[mask].std(0).max())
    assert spread["plain"] < 2.0 and spread["varied"] > 8.0
    look = json.loads((varied / "synth.json").read_text())["stats"]["appearance"]
    assert look["backdrop"]["kind"] in ("stripes", "checker", "noise", "dots")
    assert 1.5 <= look["light_energy"] <= 5.0
    assert json.loads((varied / "synth.json").read_text())["config"]["appearance"] == "varied"
