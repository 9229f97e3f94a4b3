"""`d3human synth --dynamics sim`: the dress's skirt simulated with Blender's cloth solver.

One 6-frame, 64 px dress sequence. The motion turns once per sequence, so 6 frames at the
default 30 fps would spin the dress at 5 turns a second; at 8 fps a turn takes 0.75 s,
about as fast as the 24-frame benchmark sequences at 30 fps. The skinned reference is
posed here from the written files (canonical cloth, cloth_skin.npz, exact motion), not
taken from the generator.
"""

import json
import time

import numpy as np
import pytest
import torch

from d3human_addon import cli
from d3human_addon.core.body import BodyModel, load_body_model, load_motion
from d3human_addon.core.geometry.sdf import MeshSDF
from d3human_addon.core.io.ply import read_mesh
from d3human_addon.core.io.sequence import load_sequence, validate
from d3human_addon.core.render.camera import Camera
from d3human_addon.core.render.shading import rasterize_mesh, render_face_labels
from d3human_addon.core.synth.dynamics import ClothSolver, pin_weights, top_loop_distance
from d3human_addon.core.synth.registry import GARMENTS

FRAMES = 6
COLLISION_DISTANCE = ClothSolver().collision_distance


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dynamics") / "seq"
    start = time.perf_counter()
    code = cli.main(["synth", str(folder), "--garment", "dress", "--frames", str(FRAMES),
                     "--fps", "8", "--resolution", "64", "--samples", "2",
                     "--dynamics", "sim"])
    seconds = time.perf_counter() - start
    assert code == 0
    gt = folder / "ground_truth"
    canonical, faces = read_mesh(gt / "canonical_cloth.ply")
    motion = load_motion(gt / "motion.npz")
    body = load_body_model("anny")
    with torch.no_grad():
        posed = body.forward(**body.params_from_motion(motion))
        skinned = BodyModel.skin(torch.from_numpy(canonical),
                                 torch.from_numpy(np.load(gt / "cloth_skin.npz")["weights"]),
                                 posed.bone_transforms).numpy()
    frames = [read_mesh(gt / "frames" / f"cloth_{i:06d}.ply")[0] for i in range(FRAMES)]
    bodies = [read_mesh(gt / "frames" / f"body_{i:06d}.ply") for i in range(FRAMES)]
    info = json.loads((folder / "synth.json").read_text())
    distance = top_loop_distance(canonical.astype(np.float64), faces)
    return {"folder": folder, "seconds": seconds, "info": info, "faces": faces,
            "cloth": np.stack(frames), "skinned": skinned, "bodies": bodies,
            "shell": body.shell_faces().numpy(), "distance": distance}


def test_sequence_is_valid_and_records_the_simulation(sim_run):
    assert validate(sim_run["folder"]).ok
    info = sim_run["info"]
    assert info["config"]["dynamics"] == "sim"
    dynamics = info["stats"]["dynamics"]
    assert dynamics["simulated_pieces"] == ["dress"]
    assert dynamics["solver"]["collision_distance"] == pytest.approx(COLLISION_DISTANCE)
    assert dynamics["max_penetration_m"] < COLLISION_DISTANCE
    assert sim_run["seconds"] < 120, f"synth --dynamics sim took {sim_run['seconds']:.0f} s"


def test_skirt_swings_and_drapes_away_from_its_skinned_version(sim_run):
    distance = sim_run["distance"]
    hem = distance > distance.max() - 0.005
    offset = np.linalg.norm(sim_run["cloth"] - sim_run["skinned"], axis=-1)
    per_frame = offset[:, hem].mean(axis=1)
    # Measured: 40-155 mm a frame (the flare drops under gravity, then lags the turn).
    assert per_frame.min() > 0.015, per_frame
    assert per_frame.mean() > 0.04, per_frame
    assert np.isfinite(sim_run["cloth"]).all() and offset.max() < 0.5


def test_pinned_cloth_follows_the_skinned_dress(sim_run):
    pinned = pin_weights(sim_run["distance"], GARMENTS["dress"].pieces[0].pin) >= 1.0
    assert pinned.sum() > 1000
    offset = np.linalg.norm(sim_run["cloth"] - sim_run["skinned"], axis=-1)[:, pinned]
    allowed = 0.001 + sim_run["info"]["stats"]["max_collision_push_m"]
    assert offset.max() < allowed, offset.max()


def test_cloth_stays_outside_the_body(sim_run):
    for i, (verts, _) in enumerate(sim_run["bodies"]):
        signed = MeshSDF(verts, sim_run["shell"])(sim_run["cloth"][i].astype(np.float64))
        assert signed.min() > -COLLISION_DISTANCE, (i, signed.min())


def test_rendered_masks_show_the_simulated_cloth(sim_run):
    seq = load_sequence(sim_run["folder"])
    faces = sim_run["faces"]
    better = []
    for i in range(FRAMES):
        K, world_to_camera = seq.camera(i)
        camera = Camera(torch.from_numpy(K), torch.from_numpy(world_to_camera), seq.width,
                        seq.height)
        mask = seq.mask(i) == 2
        ious = []
        for cloth in (sim_run["cloth"][i], sim_run["skinned"][i]):
            body_v, body_f = sim_run["bodies"][i]
            verts = torch.from_numpy(np.concatenate([body_v, cloth]).astype(np.float32))
            all_faces = torch.from_numpy(np.concatenate([body_f, faces + len(body_v)]))
            labels = torch.cat([torch.ones(len(body_f)), torch.full((len(faces),), 2.0)])
            drawn = render_face_labels(rasterize_mesh(camera, verts, all_faces),
                                       labels.long())[0].numpy() == 2
            ious.append(np.sum(drawn & mask) / np.sum(drawn | mask))
        assert ious[0] > 0.9, (i, ious)
        better.append(ious[0] - ious[1])
    assert np.mean(better) > 0.03, better



def test_skinned_by_default_writes_prepare_s_data_as_it_is(monkeypatch, tmp_path):
    """The default never reaches the simulation: what is written is prepare()'s own
    SynthData object (its arrays, bit for bit, as before `--dynamics` existed)."""
    from d3human_addon.core.synth import dynamics, sequence

    prepared, written = object(), []

    def write(folder, data, render):
        written.append(data)
        return {"render": {"seconds_per_frame": 0.0}, "stats": {"prepare_seconds": 0.0}}

    monkeypatch.setattr(sequence, "prepare", lambda config: prepared)
    monkeypatch.setattr(sequence, "write_sequence", write)
    monkeypatch.setattr(dynamics, "simulate", lambda *args: pytest.fail("simulated"))
    assert sequence.SynthConfig().dynamics == "skinned"
    assert cli.main(["synth", str(tmp_path / "seq"), "--garment", "dress"]) == 0
    assert written == [prepared]
