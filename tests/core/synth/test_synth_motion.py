"""Procedural motions and the estimator-like noise of motion.npz (iid and drift)."""

import json
from dataclasses import asdict

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from d3human_addon import cli
from d3human_addon.core.errors import ConfigError, InputError
from d3human_addon.core.synth.motion import (MAJOR_BONES, MOTIONS, NOISE_KINDS, DriftSpec,
                                             NoiseSpec, add_motion_noise, add_noise,
                                             axis_angle_matrix, build_rotations, leg_joints,
                                             noise_spec,
                                             SPECS, rotation_matrix, slow_noise)
from d3human_addon.core.synth.sequence import CAMERA_ROTATION, SynthConfig, frame_camera
from tests.core.synth.motion_noise_reference import add_noise_reference


@pytest.fixture(scope="module")
def body():
    from d3human_addon.core.body import load_body_model

    return load_body_model("anny")


def rest_legs(body):
    return leg_joints(body.bone_names, body.canonical(body.default_shape())[1].double().numpy())


def posed(body, rotations, offset):
    shape = body.default_shape()
    root = body.standing_translation(shape)[None] + torch.as_tensor(offset, dtype=torch.float32)
    pose = body.pose_from_rotations(torch.as_tensor(rotations, dtype=torch.float32), root,
                                    shape=shape)
    with torch.no_grad():
        return body.forward(shape, pose).verts.numpy()


def angle_deg(rotations):
    trace = np.trace(rotations, axis1=-2, axis2=-1)
    return np.degrees(np.arccos(np.clip((trace - 1) / 2, -1, 1)))


def test_the_registry_names_every_motion():
    assert tuple(SPECS) == MOTIONS


def test_rotation_helpers_agree():
    assert np.allclose(rotation_matrix("z", np.pi / 2) @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(axis_angle_matrix(np.array([0, 0, np.pi / 2])), rotation_matrix("z", np.pi / 2))
    assert np.allclose(axis_angle_matrix(np.zeros(3)), np.eye(3))


@pytest.mark.parametrize("motion", MOTIONS)
def test_every_motion_turns_once_around(body, motion):
    frames = 8
    rotations, offset = build_rotations(body.bone_names, frames, motion, legs=rest_legs(body))
    assert rotations.shape == (frames, 104, 3, 3) and offset.shape == (frames, 3)
    assert np.allclose(rotations @ np.swapaxes(rotations, -1, -2), np.eye(3), atol=1e-9)
    yaw = np.degrees(np.arctan2(rotations[:, 0, 1, 0], rotations[:, 0, 0, 0])) % 360
    assert np.allclose(yaw, np.arange(frames) * 360 / frames)
    limbs = [body.bone_names.index(b) for b in ("upperarm01.L", "upperleg01.R")]
    assert angle_deg(rotations[:, limbs]).max() > 3.0       # the limbs move
    # but stay moderate, save the arm raises that are the point of "raise"
    assert angle_deg(rotations[:, limbs]).max() < (110.0 if motion == "raise" else 60.0)


def test_turn_faces_the_camera_then_turns_left(body):
    shape = body.default_shape()
    rotations, offset = build_rotations(body.bone_names, 4, "turn")
    root = body.standing_translation(shape)[None] + torch.as_tensor(offset, dtype=torch.float32)
    pose = body.pose_from_rotations(torch.as_tensor(rotations, dtype=torch.float32), root, shape=shape)
    with torch.no_grad():
        verts = body.forward(shape, pose).verts.numpy()
    head = np.flatnonzero(verts[0, :, 2] > verts[0, :, 2].max() - 0.2)
    nose = head[verts[0, head, 1].argmin()]                 # frontmost head vertex (-Y)
    assert abs(verts[0, :, 2].min()) < 0.02                 # standing on z = 0
    # A quarter turn later the same vertex points along +X (turned to the person's left).
    direction = verts[1, nose, :2] - verts[1, head, :2].mean(0)
    assert direction[0] > 0.05 and abs(direction[1]) < 0.05


def test_squat_keeps_the_feet_on_the_floor(body):
    rotations, offset = build_rotations(body.bone_names, 8, "squat", legs=rest_legs(body))
    verts = posed(body, rotations, offset)
    floor = verts[:, :, 2].min(1)
    assert np.abs(floor - floor[0]).max() < 0.01            # no floating, no sinking
    top = verts[:, :, 2].max(1)
    assert top[0] - top.min() > 0.2                         # the head goes down by 20+ cm
    with pytest.raises(ValueError, match="leg joints"):
        build_rotations(body.bone_names, 8, "squat")


def test_raise_lifts_the_hands_above_the_head(body):
    rotations, offset = build_rotations(body.bone_names, 8, "raise")
    verts = posed(body, rotations, offset)
    rest = posed(body, rotations[:1] * 0 + np.eye(3), offset[:1])
    head_top = rest[0, :, 2].max()
    assert verts[:, :, 2].max() > head_top + 0.05            # hands over the head at a peak


def test_unknown_motion_is_a_user_error(body):
    with pytest.raises(InputError, match="unknown motion"):
        build_rotations(body.bone_names, 4, "moonwalk")


def test_noise_is_a_few_degrees_and_a_centimetre(body):
    rotations, offset = build_rotations(body.bone_names, 200, "walk")
    phenotype = np.full(6, 0.5)
    rng = np.random.default_rng(0)
    noisy, noisy_offset, noisy_shape = add_noise(rotations, offset, phenotype, body.bone_names,
                                                 NoiseSpec(), rng)
    error = angle_deg(np.swapaxes(rotations, -1, -2) @ noisy)     # (N, J)
    major = [body.bone_names.index(b) for b in MAJOR_BONES]
    assert 1.5 < error[:, major].mean() < 6.0
    others = sorted(set(range(104)) - set(major) - {0})
    assert np.allclose(error[:, others], 0.0, atol=1e-4)          # fingers, toes stay exact
    translation = np.linalg.norm(noisy_offset - offset, axis=1).mean()
    assert 0.004 < translation < 0.02
    assert 0 < np.abs(noisy_shape - phenotype).max() < 0.15
    same = add_noise(rotations, offset, phenotype, body.bone_names, NoiseSpec().scaled(0.0), rng)
    assert np.allclose(same[0], rotations) and np.allclose(same[1], offset)


def walk(body, frames):
    rotations, offset = build_rotations(body.bone_names, frames, "walk")
    return rotations, offset, np.array([0.6, 0.55, 0.5, 0.5, 0.5, 0.5])


def error_rotvec(exact, noisy):
    """(N, J, 3) axis-angle of each bone's left-multiplied error, radians."""
    errors = noisy @ np.swapaxes(exact, -1, -2)
    return Rotation.from_matrix(errors.reshape(-1, 3, 3)).as_rotvec().reshape(errors.shape[:-1])


def test_iid_is_bit_identical_to_the_noise_before_drift(body):
    rotations, offset, phenotype = walk(body, 24)
    spec = noise_spec("iid", NoiseSpec(), 1.7)
    assert spec == NoiseSpec().scaled(1.7)
    ours_rng, ref_rng = np.random.default_rng(5), np.random.default_rng(5)
    ours = add_motion_noise(rotations, offset, phenotype, body.bone_names, spec, ours_rng,
                            CAMERA_ROTATION)
    ref = add_noise_reference(rotations, offset, phenotype, body.bone_names, spec, ref_rng)
    for a, b in zip(ours, ref):
        assert np.array_equal(a, b)
    assert ours_rng.bit_generator.state == ref_rng.bit_generator.state   # same colours next


def test_drift_keeps_what_the_seed_draws_after_the_noise(body):
    rotations, offset, phenotype = walk(body, 12)
    iid_rng, drift_rng = np.random.default_rng(3), np.random.default_rng(3)
    add_noise(rotations, offset, phenotype, body.bone_names, NoiseSpec(), iid_rng)
    first = add_motion_noise(rotations, offset, phenotype, body.bone_names, DriftSpec(),
                             drift_rng, CAMERA_ROTATION)
    assert iid_rng.bit_generator.state == drift_rng.bit_generator.state
    again = add_motion_noise(rotations, offset, phenotype, body.bone_names, DriftSpec(),
                             np.random.default_rng(3), CAMERA_ROTATION)
    for a, b in zip(first, again):                                     # seeded: reproducible
        assert np.array_equal(a, b)


def test_slow_noise_has_unit_variance_and_its_correlation():
    x = slow_noise(np.random.default_rng(0), 20000, (4,), 10.0)
    assert x.shape == (20000, 4)
    assert abs(x.var() - 1.0) < 0.1
    for lag in (1, 5, 10, 20):
        acf = np.mean(x[lag:] * x[:-lag]) / np.mean(x * x)
        assert abs(acf - np.exp(-(lag / 10.0) ** 2)) < 0.06, lag


def test_drift_is_slow_a_few_degrees_and_on_every_bone(body):
    rotations, offset, phenotype = walk(body, 200)
    noisy, _, _ = add_motion_noise(rotations, offset, phenotype, body.bone_names, DriftSpec(),
                                   np.random.default_rng(0), CAMERA_ROTATION)
    assert np.allclose(noisy @ np.swapaxes(noisy, -1, -2), np.eye(3), atol=1e-9)
    error = error_rotvec(rotations, noisy)                           # (N, 104, 3)
    assert error.shape[1] == len(body.bone_names) == 104
    angle = np.degrees(np.linalg.norm(error, axis=-1))
    assert angle.mean(0).min() > 0.5                                 # every bone, fingers too
    limbs = angle[:, 1:]
    assert 1.0 < limbs.mean() < 5.0                                  # a few degrees
    # Lag-1 autocorrelation of each bone's error (it is zero-mean by construction).
    lag1 = np.sum(error[1:] * error[:-1], axis=(0, 2)) / np.sum(error * error, axis=(0, 2))
    assert lag1.min() > 0.8, lag1.min()
    # Not i.i.d.: the frame-to-frame change is far smaller than the error itself.
    assert np.abs(np.diff(error, axis=0)).mean() < 0.5 * np.abs(error).mean()


@pytest.mark.parametrize("turn_deg", [0.0, 90.0])
def test_root_drifts_most_along_the_cameras_depth_axis(body, turn_deg):
    # The real camera (looking along +Y) and one turned to look along -X.
    camera = CAMERA_ROTATION @ rotation_matrix("z", np.radians(turn_deg)).T
    rotations, offset, phenotype = walk(body, 400)
    noisy, noisy_offset, _ = add_motion_noise(rotations, offset, phenotype, body.bone_names,
                                              DriftSpec(), np.random.default_rng(1), camera)
    in_camera = (noisy_offset - offset) @ camera.T                  # x, y across; z depth
    spread = np.sqrt(np.mean(in_camera ** 2, axis=0))
    assert spread[2] > 2.5 * spread[:2].max(), spread
    assert 0.01 < spread[2] < 0.06
    # The whole body's orientation drifts too, least about the viewing axis (in-plane).
    root = error_rotvec(rotations[:, :1], noisy[:, :1])[:, 0] @ camera.T
    root_deg = np.degrees(np.sqrt(np.mean(root ** 2, axis=0)))
    assert root_deg.min() > 0.5 and root_deg[2] == root_deg.min(), root_deg


def test_drift_gets_the_phenotype_wrong_and_scales_to_nothing(body):
    rotations, offset, phenotype = walk(body, 12)
    _, _, shape = add_motion_noise(rotations, offset, phenotype, body.bone_names, DriftSpec(),
                                   np.random.default_rng(2), CAMERA_ROTATION)
    assert 0 < np.abs(shape - phenotype).max() < 0.15 and (0 <= shape).all() and (shape <= 1).all()
    zero = noise_spec("drift", NoiseSpec(), 0.0)
    assert zero.correlation_frames == DriftSpec().correlation_frames
    exact = add_motion_noise(rotations, offset, phenotype, body.bone_names, zero,
                             np.random.default_rng(2), CAMERA_ROTATION)
    assert np.allclose(exact[0], rotations) and np.allclose(exact[1], offset)
    assert np.array_equal(exact[2], phenotype)


def test_the_noise_uses_the_synthetic_cameras_axes():
    points = np.random.default_rng(0).normal(size=(50, 3))
    _, world_to_camera = frame_camera(points, 64, 45.0)
    assert np.array_equal(world_to_camera[:3, :3], CAMERA_ROTATION)
    assert np.array_equal(CAMERA_ROTATION[2], [0.0, 1.0, 0.0])      # depth = world +Y


def test_unknown_motion_noise_is_an_error():
    with pytest.raises(InputError, match="unknown motion noise 'gauss'"):
        noise_spec("gauss", NoiseSpec(), 1.0)
    with pytest.raises(ConfigError, match="motion_noise 'gauss': choose one of iid, drift"):
        SynthConfig(motion_noise="gauss").check()


def test_cli_offers_the_noise_kinds(capsys):
    parser, _ = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices["synth"]
    option = next(a for a in sub._actions if "--motion-noise" in a.option_strings)
    assert tuple(option.choices) == NOISE_KINDS and option.default == "iid"
    assert sub.parse_args(["out", "--motion-noise", "drift"]).motion_noise == "drift"
    with pytest.raises(SystemExit) as exit_:
        cli.main(["synth", "out", "--motion-noise", "gauss"])
    assert exit_.value.code == 2
    assert "invalid choice: 'gauss'" in capsys.readouterr().err


def test_synth_records_drift_in_synth_json(body, tmp_path):
    pytest.importorskip("bpy")
    from d3human_addon.core.body import load_motion

    folder = tmp_path / "seq"
    assert cli.main(["synth", str(folder), "--frames", "6", "--resolution", "64", "--samples",
                     "4", "--motion-noise", "drift"]) == 0
    info = json.loads((folder / "synth.json").read_text())
    assert info["config"]["motion_noise"] == "drift"
    assert info["noise"] == {"kind": "drift", **json.loads(json.dumps(asdict(DriftSpec())))}
    noisy = load_motion(folder / "motion.npz")
    exact = load_motion(folder / "ground_truth" / "motion.npz")
    changed = np.abs(noisy["pose"][:, :, :3, :3] - exact["pose"][:, :, :3, :3]).max(axis=(0, 2, 3))
    assert (changed > 1e-4).all()                                    # all 104 bones
