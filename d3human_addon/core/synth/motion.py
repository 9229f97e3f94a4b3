"""Procedural motions for anny in its "local-ref" pose parameterization, and estimator noise.

Motions are bone rotations on top of anny's rest A-pose; `AnnyBody.pose_from_rotations`
turns them into anny's "local-ref" pose (motion.npz "pose", (N, 104, 4, 4)). Bone c turns
about its own head, in world axes as carried by its parents; bone 0 turns the whole body
about the root (pelvis). anny faces -Y with Z up, so:
- a rotation about +X by a positive angle swings a limb hanging down *backwards* (+Y);
- a rotation about +Y by a negative angle lifts the left arm (+X side) sideways; the right
  arm mirrors it (positive angle);
- a rotation about +Z turns the person to their left.

Every motion turns the person once around (root yaw 0 -> 360 degrees over the frames, the
last frame one step short of a full turn) while the limbs move; amplitudes stay small
enough that the garments built in garments.py follow by skinning without tearing.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..errors import InputError

MOTIONS = ("turn", "walk", "dance")


def rotation_matrix(axis: str, angle: np.ndarray) -> np.ndarray:
    """Rotation about a world axis ('x', 'y' or 'z'); angle (...,) radians -> (..., 3, 3)."""
    angle = np.asarray(angle, np.float64)
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(c), np.zeros_like(c)
    rows = {"x": [[one, zero, zero], [zero, c, -s], [zero, s, c]],
            "y": [[c, zero, s], [zero, one, zero], [-s, zero, c]],
            "z": [[c, -s, zero], [s, c, zero], [zero, zero, one]]}[axis]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def axis_angle_matrix(vectors: np.ndarray) -> np.ndarray:
    """Rodrigues: (..., 3) axis-angle radians -> (..., 3, 3) rotation matrices."""
    vectors = np.asarray(vectors, np.float64)
    angle = np.linalg.norm(vectors, axis=-1, keepdims=True)
    axis = vectors / np.maximum(angle, 1e-12)
    x, y, z = np.moveaxis(axis, -1, 0)
    zero = np.zeros_like(x)
    k = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(vectors.shape[:-1] + (3, 3))
    a = angle[..., None]
    return np.eye(3) + np.sin(a) * k + (1.0 - np.cos(a)) * (k @ k)


@dataclass(frozen=True)
class MotionSpec:
    """Amplitudes of one motion, degrees (swing = forward/back, positive = that much each way)."""

    arm_swing: float
    arm_raise: float          # extra abduction, mean over the cycle
    arm_raise_wave: float     # abduction oscillation
    elbow_bend: float
    leg_swing: float
    knee_bend: float
    torso_twist: float
    hip_sway_m: float         # side-to-side root translation, metres
    bob_m: float              # vertical root bob, metres
    cycles: float             # limb cycles over the sequence


SPECS = {
    "turn": MotionSpec(arm_swing=10, arm_raise=0, arm_raise_wave=6, elbow_bend=10,
                       leg_swing=6, knee_bend=6, torso_twist=4, hip_sway_m=0.0, bob_m=0.0,
                       cycles=2),
    "walk": MotionSpec(arm_swing=22, arm_raise=0, arm_raise_wave=0, elbow_bend=20,
                       leg_swing=16, knee_bend=28, torso_twist=6, hip_sway_m=0.01, bob_m=0.012,
                       cycles=3),
    "dance": MotionSpec(arm_swing=15, arm_raise=15, arm_raise_wave=15, elbow_bend=25,
                        leg_swing=10, knee_bend=20, torso_twist=12, hip_sway_m=0.03,
                        bob_m=0.02, cycles=4),
}

# Bones a pose estimator recovers (and whose noise matters); fingers, toes and face stay exact.
MAJOR_BONES = (
    "spine05", "spine03", "spine01", "neck01", "head",
    "clavicle.L", "clavicle.R", "upperarm01.L", "upperarm01.R", "lowerarm01.L",
    "lowerarm01.R", "wrist.L", "wrist.R", "upperleg01.L", "upperleg01.R",
    "lowerleg01.L", "lowerleg01.R", "foot.L", "foot.R",
)


def build_rotations(bone_labels: list[str], frames: int, motion: str,
                    leg_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Exact per-frame bone rotations and root displacement of a procedural motion.

    The rotations are what `AnnyBody.pose_from_rotations` composes onto the rest A-pose:
    bone c turns about its head in world axes as carried by its parent; bone 0 turns the
    whole body about the root head.
    Args:
        bone_labels: anny's bone order (104 names).
        frames: N >= 1.
        motion: one of MOTIONS.
        leg_scale: multiplies leg amplitudes (a skirt tolerates less leg motion).
    Returns:
        rotations (N, J, 3, 3) float64 and root_offset (N, 3) float64 metres (sway and bob,
        to add to the standing translation).
    """
    if motion not in SPECS:
        raise InputError(f"unknown motion {motion!r}; choose one of {', '.join(MOTIONS)}")
    if frames < 1:
        raise InputError(f"--frames must be at least 1, got {frames}")
    spec = SPECS[motion]
    index = {name: i for i, name in enumerate(bone_labels)}
    missing = [b for b in ("root",) + MAJOR_BONES if b not in index]
    if missing:
        raise InputError(f"body model lacks bones {missing} needed by the motions")
    t = np.arange(frames) / frames
    phase = 2.0 * np.pi * spec.cycles * t
    rad = np.radians
    rotations = np.tile(np.eye(3), (frames, len(bone_labels), 1, 1))

    def rotate(bone: str, rotation: np.ndarray) -> None:
        rotations[:, index[bone]] = rotation @ rotations[:, index[bone]]

    # Root: one full turn; sway and bob are displacements in the person's own frame.
    turn = rotation_matrix("z", 2.0 * np.pi * t)
    rotations[:, 0] = turn
    local = np.stack([spec.hip_sway_m * np.sin(phase), np.zeros_like(phase),
                      spec.bob_m * 0.5 * (1.0 - np.cos(2.0 * phase))], -1)
    root_offset = np.einsum("nij,nj->ni", turn, local)

    swing = np.sin(phase)
    rotate("spine03", rotation_matrix("z", rad(spec.torso_twist) * swing))
    rotate("head", rotation_matrix("x", rad(3.0) * np.sin(phase + 1.0)))
    for side, sign in (("L", 1.0), ("R", -1.0)):
        # Arms swing opposite to the leg on the same side, as in walking.
        arm = -sign * rad(spec.arm_swing) * swing
        lift = rad(spec.arm_raise) + rad(spec.arm_raise_wave) * 0.5 * (
            1.0 - np.cos(phase + (np.pi if sign > 0 else 0.0)))
        rotate(f"upperarm01.{side}", rotation_matrix("y", -sign * lift) @ rotation_matrix("x", arm))
        elbow = rad(spec.elbow_bend) * (0.6 + 0.4 * np.sin(phase + sign))
        rotate(f"lowerarm01.{side}", rotation_matrix("x", -elbow))
        leg = sign * rad(spec.leg_swing) * leg_scale * swing
        rotate(f"upperleg01.{side}", rotation_matrix("x", leg))
        knee = rad(spec.knee_bend) * leg_scale * np.clip(np.sin(phase + sign * np.pi / 2), 0, None)
        rotate(f"lowerleg01.{side}", rotation_matrix("x", knee))
    return rotations, root_offset


@dataclass(frozen=True)
class NoiseSpec:
    """Estimator-like noise added to the exact motion (the default is documented in the CLI).

    rotation_bias_deg / rotation_jitter_deg: per-sequence and per-frame axis-angle noise,
        standard deviation per axis, on each of MAJOR_BONES (about 3 degrees in all).
    root_bias_deg / root_jitter_deg: the same for the global (root) orientation.
    translation_bias_m / translation_jitter_m: same for the root translation, per axis.
    phenotype_sigma: per-sequence noise on each phenotype value (clipped to [0, 1]).
    """

    rotation_bias_deg: float = 1.5
    rotation_jitter_deg: float = 1.0
    root_bias_deg: float = 1.0
    root_jitter_deg: float = 0.5
    translation_bias_m: float = 0.006
    translation_jitter_m: float = 0.003
    phenotype_sigma: float = 0.03

    def scaled(self, factor: float) -> "NoiseSpec":
        return NoiseSpec(**{k: factor * v for k, v in asdict(self).items()})


def add_noise(rotations: np.ndarray, root_offset: np.ndarray, phenotype: np.ndarray,
              bone_labels: list[str], noise: NoiseSpec,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A pose estimator's view of the exact motion: bias + jitter on major joints and root.

    Args:
        rotations: (N, J, 3, 3) exact.  root_offset: (N, 3) metres.  phenotype: (6,) in [0, 1].
        rng: seeded generator.
    Returns:
        noisy rotations (N, J, 3, 3), root_offset (N, 3), phenotype (6,), float64.
    """
    n = rotations.shape[0]
    index = {name: i for i, name in enumerate(bone_labels)}
    bones = [0] + [index[b] for b in MAJOR_BONES]
    bias = np.radians([noise.root_bias_deg] + [noise.rotation_bias_deg] * len(MAJOR_BONES))
    jitter = np.radians([noise.root_jitter_deg] + [noise.rotation_jitter_deg] * len(MAJOR_BONES))
    aa = (rng.normal(size=(1, len(bones), 3)) * bias[None, :, None]
          + rng.normal(size=(n, len(bones), 3)) * jitter[None, :, None])
    noisy = rotations.copy()
    # Left-multiplied: the error is a small extra turn in the same axes as the motion.
    noisy[:, bones] = axis_angle_matrix(aa) @ noisy[:, bones]
    offset = root_offset + (rng.normal(size=(1, 3)) * noise.translation_bias_m
                            + rng.normal(size=(n, 3)) * noise.translation_jitter_m)
    shape = np.clip(phenotype + rng.normal(size=phenotype.shape) * noise.phenotype_sigma, 0, 1)
    return noisy, offset, shape
