"""Procedural motions for anny in its "local-ref" pose parameterization, and estimator noise
(`add_noise`: i.i.d. on 19 major bones; `add_drift`: slow, on every bone, deepest in depth).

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
from .registry import MOTIONS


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
    arm_lift: float = 0.0     # forward raise (shoulder flexion), peak once per cycle
    arm_side: float = 0.0     # sideways raise; with it, side and forward raises alternate
    squat: float = 0.0        # hip flexion at the bottom of a squat, once per cycle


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
    # Arms from hanging to above the shoulders, sideways and forwards in turn.
    "raise": MotionSpec(arm_swing=0, arm_raise=0, arm_raise_wave=0, elbow_bend=10,
                        leg_swing=4, knee_bend=4, torso_twist=6, hip_sway_m=0.0, bob_m=0.0,
                        cycles=2, arm_lift=90, arm_side=100),
    # Knees bend twice the hip flexion, the feet stay level, the pelvis drops accordingly.
    "squat": MotionSpec(arm_swing=0, arm_raise=5, arm_raise_wave=0, elbow_bend=15,
                        leg_swing=0, knee_bend=0, torso_twist=0, hip_sway_m=0.0, bob_m=0.0,
                        cycles=2, arm_lift=40, squat=45),
}

# Bones a pose estimator recovers (and whose noise matters); fingers, toes and face stay exact.
MAJOR_BONES = (
    "spine05", "spine03", "spine01", "neck01", "head",
    "clavicle.L", "clavicle.R", "upperarm01.L", "upperarm01.R", "lowerarm01.L",
    "lowerarm01.R", "wrist.L", "wrist.R", "upperleg01.L", "upperleg01.R",
    "lowerleg01.L", "lowerleg01.R", "foot.L", "foot.R",
)


LEG_BONES = ("upperleg01.L", "lowerleg01.L", "foot.L")  # hip, knee and ankle heads


def leg_joints(bone_labels: list[str], joints: np.ndarray) -> np.ndarray:
    """(3, 3) rest positions (metres) of the left hip, knee and ankle, from bone heads (J, 3)."""
    index = {name: i for i, name in enumerate(bone_labels)}
    return np.asarray([joints[index[b]] for b in LEG_BONES], np.float64)


def build_rotations(bone_labels: list[str], frames: int, motion: str,
                    leg_scale: float = 1.0,
                    legs: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact per-frame bone rotations and root displacement of a procedural motion.

    The rotations are what `AnnyBody.pose_from_rotations` composes onto the rest A-pose:
    bone c turns about its head in world axes as carried by its parent; bone 0 turns the
    whole body about the root head.
    Args:
        bone_labels: anny's bone order (104 names).
        frames: N >= 1.
        motion: one of MOTIONS.
        leg_scale: multiplies leg amplitudes (a skirt tolerates less leg motion).
        legs: `leg_joints` of the body (hip, knee, ankle at rest); a squat lowers the
            pelvis by as much as its bent leg raises the ankle, so the feet stay on the
            floor. Needed by the motions with a squat.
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
    if spec.arm_lift or spec.squat:
        _lift_and_squat(spec, phase, turn, rotate, root_offset, leg_scale, legs)
    return rotations, root_offset


def _lift_and_squat(spec: MotionSpec, phase, turn, rotate, root_offset, leg_scale: float,
                    legs: np.ndarray | None) -> None:
    """Arm raises and squats, each once per cycle from rest (0 at phase 0)."""
    rad = np.radians
    cycle = 0.5 * (1.0 - np.cos(phase))              # 0 -> 1 -> 0 once per cycle
    if spec.arm_side:
        # Sideways in the first half of each cycle, forwards in the second.
        up = np.sin(phase) ** 2
        first = np.sin(phase) >= 0
        side_lift, forward = rad(spec.arm_side) * up * first, rad(spec.arm_lift) * up * ~first
    else:
        side_lift, forward = np.zeros_like(phase), rad(spec.arm_lift) * cycle
    for side, sign in (("L", 1.0), ("R", -1.0)):
        rotate(f"upperarm01.{side}", rotation_matrix("y", -sign * side_lift)
               @ rotation_matrix("x", -forward))
    if spec.squat:
        if legs is None:
            raise ValueError("a squat needs the body's leg joints (motion.leg_joints)")
        hip = rad(spec.squat) * leg_scale * cycle
        rotate("spine01", rotation_matrix("x", 0.4 * hip))   # lean forward for balance
        for side in ("L", "R"):
            rotate(f"upperleg01.{side}", rotation_matrix("x", -hip))
            rotate(f"lowerleg01.{side}", rotation_matrix("x", 2.0 * hip))
            rotate(f"foot.{side}", rotation_matrix("x", -hip))
        # The ankle of the bent leg (the shin turns by thigh @ knee, both in world axes).
        thigh, knee = rotation_matrix("x", -hip), rotation_matrix("x", 2.0 * hip)
        ankle = legs[0] + thigh @ (legs[1] - legs[0]) + thigh @ knee @ (legs[2] - legs[1])
        root_offset[:, 2] -= ankle[:, 2] - legs[2, 2]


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
    index = {name: i for i, name in enumerate(bone_labels)}
    bones = [0] + [index[b] for b in MAJOR_BONES]
    bias = np.radians([noise.root_bias_deg] + [noise.rotation_bias_deg] * len(MAJOR_BONES))
    jitter = np.radians([noise.root_jitter_deg] + [noise.rotation_jitter_deg] * len(MAJOR_BONES))
    d = _iid_draws(rng, rotations.shape[0], phenotype.shape)
    aa = d["bias"] * bias[None, :, None] + d["jitter"] * jitter[None, :, None]
    noisy = rotations.copy()
    # Left-multiplied: the error is a small extra turn in the same axes as the motion.
    noisy[:, bones] = axis_angle_matrix(aa) @ noisy[:, bones]
    offset = root_offset + (d["translation_bias"] * noise.translation_bias_m
                            + d["translation_jitter"] * noise.translation_jitter_m)
    shape = np.clip(phenotype + d["phenotype"] * noise.phenotype_sigma, 0, 1)
    return noisy, offset, shape


def _iid_draws(rng: np.random.Generator, frames: int, phenotype_shape: tuple) -> dict:
    """The standard normal draws of `add_noise`, in its order (the root and MAJOR_BONES)."""
    bones = 1 + len(MAJOR_BONES)
    return {"bias": rng.normal(size=(1, bones, 3)), "jitter": rng.normal(size=(frames, bones, 3)),
            "translation_bias": rng.normal(size=(1, 3)),
            "translation_jitter": rng.normal(size=(frames, 3)),
            "phenotype": rng.normal(size=phenotype_shape)}


@dataclass(frozen=True)
class DriftSpec:
    """Estimator-like motion error (`--motion-noise drift`): slow, on every bone, and larger
    along the camera's viewing axis than across it. Standard deviations.

    Calibrated against the project's own estimator, `d3human prepare`, on the videos of
    `d3human synth` sequences (tuning seeds 0 and 1, tshirt-shorts, turn, 24 frames, 256 px,
    the true 45-degree field of view), scored against the truth in camera axes by
    `bench/motion_noise.py`; its tables are in docs/synth.md. Per-frame Procrustes error of
    the 17 joints of `prepare.scoring.EVAL_BONES`: prepare 19.4 / 18.3 mm, drift 19.5 +- 3.7
    mm (32 draws). Published estimators err more on real video (HMR 2.0, Goel et al. ICCV
    2023: 44.5 / 54.3 mm PA-MPJPE on 3DPW; `--noise-scale 2.5` gives 48.6 mm here) and most
    in depth (RootNet, Moon et al. ICCV 2019: 23.3 / 23.0 / 108.1 mm mean x / y / z root
    error on Human3.6M).

    bone_drift_deg: slow error per axis on each bone but the root (all 103 of anny's),
        isotropic, as prepare's is about equal about the camera's three axes (3.4 / 2.7 /
        2.7 degrees rms on the 19 bones it fits); sized so that the joint error matches.
    root_drift_deg: slow error of the whole body's orientation about the camera's x (right),
        y (down: a turn about the vertical) and z (viewing) axes: prepare's rms, 3.1 / 3.6,
        5.9 / 6.7 and 1.5 / 1.4 degrees (an image constrains out-of-plane turns least).
    root_drift_m: slow error of the root position along the camera's x, y and z (depth):
        prepare's varies over the frames by 4.8 / 5.1, 2.1 / 3.1 and 15.9 / 21.1 mm (std).
    jitter_deg / translation_jitter_m: independent per-frame error on every bone (root
        included, isotropic) and on the root position. Small, since prepare's error is
        smooth (its autocorrelation falls off gradually); a choice, not a measured figure.
    correlation_frames: the slow errors' autocorrelation is exp(-(lag / correlation_frames)^2)
        (lag in frames): issue 17's "correlated over ~8-12 frames". Not scaled by `scaled`.
    phenotype_sigma: per-sequence error on each phenotype value (clipped to [0, 1]), as
        iid's. On anny it moves the canonical vertices by 14.5 +- 10.2 mm, mostly through
        the height (sd 49 mm); prepare's shape error is 13.6 / 15.2 mm once its scale is
        removed. Prepare's scale error (the body 8-9% too small and 0.29-0.32 m too near,
        the size/distance ambiguity of one camera) is left out: the realistic tier keeps
        the exact camera and is scored without alignment.
    """

    bone_drift_deg: float = 1.35
    root_drift_deg: tuple[float, float, float] = (3.0, 6.0, 1.5)
    root_drift_m: tuple[float, float, float] = (0.0065, 0.005, 0.03)
    jitter_deg: float = 0.3
    translation_jitter_m: float = 0.001
    correlation_frames: float = 10.0
    phenotype_sigma: float = 0.03

    def scaled(self, factor: float) -> "DriftSpec":
        def scale(v):
            return tuple(factor * x for x in v) if isinstance(v, (tuple, list)) else factor * v

        return DriftSpec(**{k: scale(v) for k, v in asdict(self).items()
                            if k != "correlation_frames"},
                         correlation_frames=self.correlation_frames)


NOISE_KINDS = ("iid", "drift")


def noise_spec(kind: str, iid: NoiseSpec, scale: float) -> NoiseSpec | DriftSpec:
    """The scaled spec of a --motion-noise kind: `iid` (the NoiseSpec given) or `drift`."""
    if kind not in NOISE_KINDS:
        raise InputError(f"unknown motion noise {kind!r}; choose one of {', '.join(NOISE_KINDS)}")
    return iid.scaled(scale) if kind == "iid" else DriftSpec().scaled(scale)


def slow_noise(rng: np.random.Generator, frames: int, shape: tuple,
               correlation_frames: float) -> np.ndarray:
    """Stationary Gaussian process over frames, unit variance, correlated over a few frames.

    White noise filtered by a Gaussian kernel of std correlation_frames / 2, so that the
    autocorrelation at lag k is exp(-(k / correlation_frames)^2) (0.99 at lag 1 for 10
    frames, 1/e at 10). The white noise runs past both ends: no edge effects.
    Returns:
        (frames, *shape) float64.
    """
    sigma = max(correlation_frames / 2.0, 1e-6)
    radius = int(np.ceil(4.0 * sigma))
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    kernel /= np.sqrt(np.sum(kernel ** 2))
    white = rng.normal(size=(frames + 2 * radius,) + tuple(shape))
    return sum(w * white[k:k + frames] for k, w in enumerate(kernel))


def add_drift(rotations: np.ndarray, root_offset: np.ndarray, phenotype: np.ndarray,
              noise: DriftSpec, rng: np.random.Generator,
              camera_rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A pose estimator's view of the exact motion: slow error on every bone, the root
    drifting most along the camera's viewing axis, and a wrong phenotype.

    Args:
        rotations: (N, J, 3, 3) exact, as `build_rotations` makes them (bone 0 = the root).
        root_offset: (N, 3) metres, world.  phenotype: (6,) in [0, 1].
        camera_rotation: (3, 3) world -> camera rotation (OpenCV axes: z is the view ray).
    Returns:
        noisy rotations (N, J, 3, 3), root_offset (N, 3), phenotype (6,), float64.
    """
    n, bones = rotations.shape[:2]
    cam = np.asarray(camera_rotation, np.float64)
    corr = noise.correlation_frames
    # Row vectors in camera axes times the world -> camera rotation give world axes.
    root = slow_noise(rng, n, (1, 3), corr) * np.radians(noise.root_drift_deg) @ cam
    limbs = slow_noise(rng, n, (bones - 1, 3), corr) * np.radians(noise.bone_drift_deg)
    aa = (np.concatenate([root, limbs], axis=1)
          + rng.normal(size=(n, bones, 3)) * np.radians(noise.jitter_deg))
    # Left-multiplied: a small extra turn in the axes of the motion (world axes for the root;
    # the other bones' errors are isotropic, so their axes need no conversion).
    noisy = axis_angle_matrix(aa) @ rotations
    drift = slow_noise(rng, n, (3,), corr) * np.asarray(noise.root_drift_m) @ cam
    offset = root_offset + drift + rng.normal(size=(n, 3)) * noise.translation_jitter_m
    shape = np.clip(phenotype + rng.normal(size=phenotype.shape) * noise.phenotype_sigma, 0, 1)
    return noisy, offset, shape


def add_motion_noise(rotations: np.ndarray, root_offset: np.ndarray, phenotype: np.ndarray,
                     bone_labels: list[str], noise: NoiseSpec | DriftSpec,
                     rng: np.random.Generator, camera_rotation: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`add_noise` for a NoiseSpec, `add_drift` for a DriftSpec (arguments as theirs).

    Drift draws from a child of `rng` and then advances `rng` exactly as `add_noise` would,
    so that what a seed draws after the noise (the colours) is the same for both kinds.
    """
    if isinstance(noise, NoiseSpec):
        return add_noise(rotations, root_offset, phenotype, bone_labels, noise, rng)
    child = rng.spawn(1)[0]
    _iid_draws(rng, rotations.shape[0], phenotype.shape)
    return add_drift(rotations, root_offset, phenotype, noise, child, camera_rotation)
