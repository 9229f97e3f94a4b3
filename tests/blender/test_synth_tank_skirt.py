"""`d3human synth --garment tank-skirt --dynamics sim`: a simulated skirt under a skinned top.

One 6-frame, 64 px sequence at 8 fps, as tests/blender/test_synth_dynamics.py runs the
dress (whose docstring says why 8 fps). The skinned reference is posed here from the
written files (canonical cloth, cloth_skin.npz, exact motion); the pieces are runs of
vertices in synth.json's order.
"""

import json

import numpy as np
import pytest
import torch

from d3human_addon import cli
from d3human_addon.core.body import BodyModel, load_body_model, load_motion
from d3human_addon.core.geometry.sdf import MeshSDF
from d3human_addon.core.io.ply import read_mesh
from d3human_addon.core.io.sequence import validate
from d3human_addon.core.synth.dynamics import (ClothSolver, piece_of_vertex, pin_weights,
                                               top_loop_distance)
from d3human_addon.core.synth.registry import GARMENTS
from d3human_addon.core.synth.skirt import ANGLES

FRAMES = 6


@pytest.fixture(scope="module")
def tank_skirt(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tank_skirt") / "seq"
    assert cli.main(["synth", str(folder), "--garment", "tank-skirt", "--frames", str(FRAMES),
                     "--fps", "8", "--resolution", "64", "--samples", "2",
                     "--dynamics", "sim"]) == 0
    gt = folder / "ground_truth"
    canonical, faces = read_mesh(gt / "canonical_cloth.ply")
    body = load_body_model("anny")
    with torch.no_grad():
        posed = body.forward(**body.params_from_motion(load_motion(gt / "motion.npz")))
        skinned = BodyModel.skin(torch.from_numpy(canonical),
                                 torch.from_numpy(np.load(gt / "cloth_skin.npz")["weights"]),
                                 posed.bone_transforms).numpy()
    info = json.loads((folder / "synth.json").read_text())
    piece = piece_of_vertex(info["stats"])
    skirt = np.flatnonzero(piece == 1)
    skirt_faces = np.searchsorted(skirt, faces[piece[faces[:, 0]] == 1])
    return {"folder": folder, "info": info, "piece": piece, "skinned": skinned,
            "cloth": np.stack([read_mesh(gt / "frames" / f"cloth_{i:06d}.ply")[0]
                               for i in range(FRAMES)]),
            "bodies": [read_mesh(gt / "frames" / f"body_{i:06d}.ply")[0] for i in range(FRAMES)],
            "shell": body.shell_faces().numpy(), "skirt": skirt,
            "distance": top_loop_distance(canonical[skirt].astype(np.float64), skirt_faces)}


def test_only_the_skirt_is_simulated_and_the_tank_stays_skinned(tank_skirt):
    assert validate(tank_skirt["folder"]).ok
    stats = tank_skirt["info"]["stats"]
    assert [p["name"] for p in stats["pieces"]] == ["tank", "skirt"]
    assert stats["dynamics"]["simulated_pieces"] == ["skirt"]
    tank = tank_skirt["piece"] == 0
    offset = np.linalg.norm(tank_skirt["cloth"] - tank_skirt["skinned"], axis=-1)[:, tank]
    assert offset.max() < 1e-5 + stats["max_collision_push_m"], offset.max()


def test_the_hem_swings_by_centimetres_and_the_waistband_holds(tank_skirt):
    skirt, distance = tank_skirt["skirt"], tank_skirt["distance"]
    offset = np.linalg.norm(tank_skirt["cloth"] - tank_skirt["skinned"], axis=-1)[:, skirt]
    hem = distance > distance.max() - 0.005
    per_frame = offset[:, hem].mean(axis=1)
    # Measured: 90-230 mm a frame (the flare falls and the skirt lags and winds in the turn).
    assert per_frame.min() > 0.02 and per_frame.mean() > 0.05, per_frame
    assert np.isfinite(offset).all() and offset.max() < 0.5
    pinned = pin_weights(distance, GARMENTS["tank-skirt"].pieces[1].pin) >= 1.0
    assert pinned.sum() >= 3 * ANGLES               # the top rings of the waistband
    allowed = 0.001 + tank_skirt["info"]["stats"]["max_collision_push_m"]
    assert offset[:, pinned].max() < allowed, offset[:, pinned].max()


def test_the_skirt_stays_outside_the_body(tank_skirt):
    depth = ClothSolver().collision_distance
    assert tank_skirt["info"]["stats"]["dynamics"]["max_penetration_m"] < depth
    for i, verts in enumerate(tank_skirt["bodies"]):
        signed = MeshSDF(verts, tank_skirt["shell"])(
            tank_skirt["cloth"][i, tank_skirt["skirt"]].astype(np.float64))
        assert signed.min() > -depth, (i, signed.min())
