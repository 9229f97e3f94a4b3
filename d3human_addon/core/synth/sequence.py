"""Synthetic clothed-human sequences with exact ground truth (`d3human synth`).

    data = prepare(SynthConfig(garment="tshirt-shorts", frames=24, resolution=256))
    write_sequence(folder, data, render=scene.render_synth.render_sequence)

`prepare` does everything but the pixels: an anny body with a phenotype, a procedural
garment skinned to it, a motion (exact, and noisy like a pose estimator's), the posed
meshes, a static camera framing every frame, and the RenderSpec for Cycles. The renderer
is passed in because core never imports bpy.

Folder written (DESIGN.md section 3): sequence.json, camera.json, motion.npz (noisy),
images/ masks/ normals/, video.mp4, synth.json (the recipe), ground_truth/ with
motion.npz (exact), canonical_body.ply, canonical_cloth.ply, cloth_skin.npz (garment
weights) and frames/{body,cloth}_NNNNNN.ply (posed, world space, metres).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..config import raise_first_failure
from ..errors import InputError
from ..io.atomic import save_npz, write_json
from ..io.ply import write_ply
from . import garments as G
from .inputs import INPUT_KINDS
from .motion import (MOTIONS, NOISE_KINDS, NoiseSpec, add_motion_noise, build_rotations,
                     leg_joints, noise_spec)
from .registry import APPEARANCES, DYNAMICS, GARMENTS, SynthGarment
from .rig import BodyRig
from .scene_spec import LABEL_BODY, LABEL_CLOTH, MaterialSpec, MeshTrack, RenderSpec
from .skinning import garment_weights, resolve_collisions

PHENOTYPE_RANGES = {"gender": (0.0, 1.0), "age": (0.45, 0.75), "muscle": (0.3, 0.7),
                    "weight": (0.3, 0.7), "height": (0.35, 0.75), "proportions": (0.4, 0.6)}
SKIN_TONES = ((0.80, 0.56, 0.44), (0.62, 0.42, 0.30), (0.40, 0.25, 0.16), (0.88, 0.70, 0.58))
CLOTH_COLOURS = ((0.70, 0.08, 0.08), (0.08, 0.20, 0.60), (0.10, 0.45, 0.15), (0.85, 0.65, 0.10),
                 (0.35, 0.10, 0.50), (0.05, 0.05, 0.05), (0.90, 0.90, 0.88))
PATTERNS = ("stripes", "checker", "noise", "dots")
FRAME_MARGIN = 1.12       # image-space margin around the person's extent over all frames
# world -> camera rotation of `frame_camera`: level, looking along +Y (camera z = world Y)
CAMERA_ROTATION = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class SynthConfig:
    """Recipe of a synthetic sequence (every field is recorded in synth.json).

    phenotype: 6 values in [0, 1] (anny's order) or None for a seeded random adult.
    noise_scale: multiplies the default NoiseSpec (0 gives motion.npz == ground truth).
    motion_noise: "iid" (NoiseSpec) | "drift" (motion.DriftSpec: slow error on every
        bone, the root drifting most along the view ray); noise_scale scales either.
    inputs: "exact" | "masks" | "prepared" (inputs.INPUT_KINDS; applied by
        inputs.replace_inputs after rendering).
    dynamics: "skinned" | "sim" (registry.DYNAMICS; "sim" is applied by dynamics.simulate).
    appearance: "plain" | "varied" (APPEARANCES; `vary_appearance`).
    fov_deg: vertical field of view of the camera.
    """

    garment: str = "tshirt-shorts"
    frames: int = 24
    resolution: int = 256
    motion: str = "turn"
    seed: int = 0
    fps: int = 30
    samples: int = 16
    threads: int = 2
    fov_deg: float = 45.0
    phenotype: tuple[float, ...] | None = None
    noise: NoiseSpec = field(default_factory=NoiseSpec)
    noise_scale: float = 1.0
    motion_noise: str = "iid"
    inputs: str = "exact"
    dynamics: str = "skinned"
    appearance: str = "plain"

    def check(self) -> None:
        """ConfigError naming the first setting out of range (the CLI's flags share the
        names: --frames is frames, --fov is fov_deg)."""
        phenotype_ok = self.phenotype is None or (
            len(self.phenotype) == 6 and 0 <= min(self.phenotype) and max(self.phenotype) <= 1)
        raise_first_failure([
            (self.garment in GARMENTS, f"garment {self.garment!r}: choose one of "
                                       f"{', '.join(GARMENTS)}"),
            (self.motion in MOTIONS, f"motion {self.motion!r}: choose one of "
                                     f"{', '.join(MOTIONS)}"),
            (1 <= self.frames <= 10000, f"frames must be in 1..10000, got {self.frames}"),
            (16 <= self.resolution <= 4096,
             f"resolution must be in 16..4096 pixels, got {self.resolution}"),
            (self.samples >= 1 and self.threads >= 1 and self.fps >= 1,
             "samples, threads and fps must be positive"),
            (10.0 <= self.fov_deg <= 120.0,
             f"fov_deg must be in 10..120 degrees, got {self.fov_deg}"),
            (self.noise_scale >= 0, f"noise_scale must be >= 0, got {self.noise_scale}"),
            (self.motion_noise in NOISE_KINDS, f"motion_noise {self.motion_noise!r}: choose "
                                               f"one of {', '.join(NOISE_KINDS)}"),
            (self.inputs in INPUT_KINDS, f"inputs {self.inputs!r}: choose one of "
                                         f"{', '.join(INPUT_KINDS)}"),
            (self.dynamics in DYNAMICS, f"dynamics {self.dynamics!r}: choose one of "
                                        f"{', '.join(DYNAMICS)}"),
            (self.appearance in APPEARANCES, f"appearance {self.appearance!r}: choose one "
                                             f"of {', '.join(APPEARANCES)}"),
            (phenotype_ok, "phenotype needs 6 values in [0, 1]"),
        ], "synthetic sequence")


@dataclass
class SynthData:
    """Everything `write_sequence` writes. Arrays float32 unless said.

    body_faces, cloth_faces: (F, 3) int32.  canonical_body (V, 3), canonical_cloth (G, 3).
    body_frames (N, V, 3), cloth_frames (N, G, 3): posed, world, metres.
    cloth_weights: (G, J).  motion_exact, motion_noisy: motion.npz dicts.
    K (3, 3), world_to_camera (4, 4) float64.  render: the RenderSpec.  stats: what
    synth.json records of the build (sizes, timings, the garment's pieces and cloth kinds).
    """

    config: SynthConfig
    body_faces: np.ndarray
    cloth_faces: np.ndarray
    canonical_body: np.ndarray
    canonical_cloth: np.ndarray
    body_frames: np.ndarray
    cloth_frames: np.ndarray
    cloth_weights: np.ndarray
    bone_labels: list[str]
    motion_exact: dict
    motion_noisy: dict
    K: np.ndarray
    world_to_camera: np.ndarray
    render: RenderSpec
    stats: dict


def random_phenotype(rng: np.random.Generator) -> np.ndarray:
    """A plausible adult, (6,) float64 in anny's phenotype order."""
    return np.array([rng.uniform(*PHENOTYPE_RANGES[k]) for k in PHENOTYPE_RANGES])


def frame_camera(points: np.ndarray, resolution: int, fov_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """A level camera on the -Y side looking along +Y that sees every point with a margin.

    Args:
        points: (P, 3) world points of all frames.
    Returns:
        K (3, 3) and world_to_camera (4, 4), float64, OpenCV conventions.
    """
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo) * FRAME_MARGIN
    tan = math.tan(math.radians(fov_deg) / 2.0)
    # Extent is measured on the nearest plane of the box, where perspective enlarges it most.
    distance = max(half[2], half[0]) / tan
    eye = np.array([centre[0], lo[1] - distance, centre[2]])
    rotation = CAMERA_ROTATION
    world_to_camera = np.eye(4)
    world_to_camera[:3, :3] = rotation
    world_to_camera[:3, 3] = -rotation @ eye
    focal = 0.5 * resolution / tan
    c = (resolution - 1) / 2.0
    K = np.array([[focal, 0.0, c], [0.0, focal, c], [0.0, 0.0, 1.0]])
    return K, world_to_camera


def _materials(rng: np.random.Generator, garment: SynthGarment) -> tuple[MaterialSpec, tuple]:
    """The skin, and one two-colour pattern per garment piece (material slot = piece id)."""
    skin = MaterialSpec("skin", SKIN_TONES[rng.integers(len(SKIN_TONES))], roughness=0.5)
    # At least four colours are drawn whatever the piece count, so a seed keeps its colours.
    picks = rng.choice(len(CLOTH_COLOURS), size=2 * max(2, len(garment.pieces)), replace=False)
    colour = [CLOTH_COLOURS[i] for i in picks]
    return skin, tuple(MaterialSpec(piece.pattern, colour[2 * k], colour[2 * k + 1],
                                    scale=piece.pattern_scale, roughness=0.8)
                       for k, piece in enumerate(garment.pieces))


def vary_appearance(seed: int, skin: MaterialSpec, cloth: tuple[MaterialSpec, ...]) -> dict:
    """The "varied" look of a seed: RenderSpec/MeshTrack fields {"skin", "cloth",
    "background", "backdrop", "light_direction", "light_energy", "light_color"}.

    Drawn from a stream of its own, so a seed's body, garment, motion and colours are the
    same under either appearance: each piece keeps its two colours and gets a pattern kind,
    a scale (x0.5-2 of the garment's) and a roughness; the skin tone is a blend of two of
    SKIN_TONES; the sun comes from anywhere in front of the person and above the horizon,
    1.5-5 W/m^2, warm or cool; the world is a grey of 0.15-0.7 that camera rays see as a
    two-colour pattern.
    """
    rng = np.random.default_rng([seed, 1])
    pieces = tuple(dataclasses.replace(
        m, kind=PATTERNS[rng.integers(len(PATTERNS))],
        scale=float(m.scale * np.exp(rng.uniform(np.log(0.5), np.log(2.0)))),
        roughness=float(rng.uniform(0.4, 0.9))) for m in cloth)
    a, b = rng.choice(len(SKIN_TONES), size=2, replace=False)
    t = rng.uniform()
    tone = (1 - t) * np.asarray(SKIN_TONES[a]) + t * np.asarray(SKIN_TONES[b])
    direction = (rng.uniform(-0.9, 0.9), rng.uniform(0.1, 0.9), 1.0)
    warmth = rng.uniform(-1.0, 1.0) * 0.15
    light_color = (1.0, 1.0 - abs(warmth) / 2, 1.0 - warmth) if warmth > 0 else (
        1.0 + warmth, 1.0 + warmth / 2, 1.0)
    grey = rng.uniform(0.15, 0.7)
    colours = rng.uniform(0.05, 0.9, size=(2, 3))
    backdrop = MaterialSpec(PATTERNS[rng.integers(len(PATTERNS))],
                            tuple(map(float, colours[0])), tuple(map(float, colours[1])),
                            scale=float(rng.uniform(3.0, 12.0)))
    return {"skin": dataclasses.replace(skin, color_a=tuple(map(float, tone))), "cloth": pieces,
            "background": (float(grey),) * 3, "backdrop": backdrop,
            "light_direction": tuple(map(float, direction)),
            "light_energy": float(rng.uniform(1.5, 5.0)), "light_color": light_color}


def _pose(body, rotations, offset, shape) -> "np.ndarray":
    import torch

    shape_t = torch.as_tensor(shape, dtype=torch.float32)
    root = body.standing_translation(shape_t)[None] + torch.as_tensor(offset, dtype=torch.float32)
    return body.pose_from_rotations(torch.as_tensor(rotations, dtype=torch.float32), root,
                                    shape=shape_t)


def _motion_dict(body, pose, shape) -> dict:
    return {"body_model": np.asarray("anny"), "bone_labels": np.asarray(body.bone_names),
            "phenotype": np.asarray(shape, np.float32),
            "pose": pose.detach().cpu().numpy().astype(np.float32)}


def prepare(config: SynthConfig) -> SynthData:
    """Build the bodies, garment, motions, camera and RenderSpec of a sequence (no pixels)."""
    import torch

    from ..body import BodyModel, load_body_model
    from ..render.camera import Camera, to_blender

    config.check()
    tic = time.perf_counter()
    rng = np.random.default_rng(config.seed)
    body = load_body_model("anny")
    phenotype = (np.asarray(config.phenotype, np.float64) if config.phenotype is not None
                 else random_phenotype(rng))
    shape = torch.as_tensor(phenotype, dtype=torch.float32)
    verts, joints = body.canonical(shape)
    faces = body.faces.cpu().numpy()
    rig = BodyRig(verts.double().numpy(), faces.astype(np.int64),
                    body.skinning_weights().double().cpu().numpy(), list(body.bone_names),
                    joints.double().numpy(), body.shell_faces().cpu().numpy().astype(np.int64))
    entry = GARMENTS[config.garment]
    garment = G.build_garment(rig, config.garment, seed=config.seed)
    weights = garment_weights(garment, rig)

    legs = leg_joints(rig.bone_labels, rig.joints)
    rotations, offset = build_rotations(rig.bone_labels, config.frames, config.motion,
                                        entry.leg_motion_scale, legs)
    noisy_rot, noisy_off, noisy_shape = add_motion_noise(
        rotations, offset, phenotype, rig.bone_labels,
        noise_spec(config.motion_noise, config.noise, config.noise_scale), rng, CAMERA_ROTATION)
    with torch.no_grad():
        pose = _pose(body, rotations, offset, phenotype)
        noisy_pose = _pose(body, noisy_rot, noisy_off, noisy_shape)
        posed = body.forward(shape, pose)
        cloth = BodyModel.skin(torch.as_tensor(garment.verts, dtype=torch.float32),
                               torch.as_tensor(weights, dtype=torch.float32),
                               posed.bone_transforms)
    body_frames = posed.verts.numpy().astype(np.float64)
    cloth_frames = np.stack([resolve_collisions(c, b, rig.outer_faces, faces=garment.faces)
                             for c, b in zip(cloth.numpy(), body_frames)])
    pushed = float(np.abs(cloth_frames - cloth.numpy()).max())

    K, world_to_camera = frame_camera(np.concatenate([body_frames.reshape(-1, 3),
                                                      cloth_frames.reshape(-1, 3)]),
                                      config.resolution, config.fov_deg)
    blender = to_blender(Camera(torch.from_numpy(K), torch.from_numpy(world_to_camera),
                                config.resolution, config.resolution))
    skin, cloth_materials = _materials(rng, entry)
    look = {}
    if config.appearance == "varied":
        look = vary_appearance(config.seed, skin, cloth_materials)
        skin, cloth_materials = look.pop("skin"), look.pop("cloth")
    piece_of_face = garment.pieces[garment.faces[:, 0]].astype(np.int32)
    tracks = (
        MeshTrack("Body", LABEL_BODY, faces.astype(np.int32), body_frames.astype(np.float32),
                  rig.verts.astype(np.float32), (skin,), np.zeros(len(faces), np.int32)),
        MeshTrack("Cloth", LABEL_CLOTH, garment.faces.astype(np.int32),
                  cloth_frames.astype(np.float32), garment.verts.astype(np.float32),
                  cloth_materials, piece_of_face),
    )
    render = RenderSpec(config.resolution, config.resolution, K, world_to_camera, blender, tracks,
                        samples=config.samples, threads=config.threads, seed=config.seed,
                        **look)
    stats = {"phenotype": phenotype.tolist(), "noisy_phenotype": noisy_shape.tolist(),
             "body_vertices": int(len(rig.verts)), "cloth_vertices": int(len(garment.verts)),
             "cloth_faces": int(len(garment.faces)),
             # canonical_cloth.ply holds the pieces in this order, each a run of vertices
             "pieces": [{"name": piece.name, "cloth_kind": piece.cloth_kind,
                         "vertices": int(np.count_nonzero(garment.pieces == k))}
                        for k, piece in enumerate(entry.pieces)],
             "appearance": {"skin": skin.color_a,
                            "patterns": [(m.kind, m.scale) for m in cloth_materials],
                            **{k: asdict(v) if k == "backdrop" else v
                               for k, v in look.items()}},
             "leg_joints_m": legs.tolist(), "max_collision_push_m": pushed,
             "prepare_seconds": time.perf_counter() - tic}
    return SynthData(config, faces.astype(np.int32), garment.faces.astype(np.int32),
                     rig.verts.astype(np.float32), garment.verts.astype(np.float32),
                     body_frames.astype(np.float32), cloth_frames.astype(np.float32),
                     weights.astype(np.float32), list(rig.bone_labels),
                     _motion_dict(body, pose, phenotype),
                     _motion_dict(body, noisy_pose, noisy_shape), K, world_to_camera, render, stats)


def write_ground_truth(folder: str | os.PathLike, data: SynthData) -> None:
    """sequence files that need no rendering: camera, motions, ground truth meshes."""
    from ..body import save_motion

    folder = Path(folder)
    cfg = data.config
    write_json(folder / "sequence.json", {
        "format": "d3human-sequence", "version": 1, "fps": cfg.fps, "width": cfg.resolution,
        "height": cfg.resolution, "frames": cfg.frames, "body_model": "anny"})
    write_json(folder / "camera.json", {"K": data.K.tolist(),
                                        "world_to_camera": data.world_to_camera.tolist()})
    for path, motion in ((folder / "motion.npz", data.motion_noisy),
                         (folder / "ground_truth" / "motion.npz", data.motion_exact)):
        save_motion(path, "anny", **{k: v for k, v in motion.items() if k != "body_model"})
    gt = folder / "ground_truth"
    write_ply(gt / "canonical_body.ply", data.canonical_body, data.body_faces)
    write_ply(gt / "canonical_cloth.ply", data.canonical_cloth, data.cloth_faces)
    save_npz(gt / "cloth_skin.npz", bone_labels=np.asarray(data.bone_labels),
             weights=data.cloth_weights)
    for i in range(cfg.frames):
        write_ply(gt / "frames" / f"body_{i:06d}.ply", data.body_frames[i], data.body_faces)
        write_ply(gt / "frames" / f"cloth_{i:06d}.ply", data.cloth_frames[i], data.cloth_faces)


def encode_video(folder: str | os.PathLike, fps: int) -> Path:
    """images/*.png -> video.mp4 (OpenCV 'mp4v'), so importers can be tested on a video."""
    import cv2

    folder = Path(folder)
    frames = sorted((folder / "images").glob("[0-9]" * 6 + ".png"))
    if not frames:
        raise InputError(f"{folder / 'images'}: no frames to encode")
    first = cv2.imread(str(frames[0]))
    height, width = first.shape[:2]
    path = folder / "video.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps),
                             (width, height))
    if not writer.isOpened():
        raise InputError(f"{path}: OpenCV cannot write mp4v video here")
    try:
        for frame in frames:
            writer.write(cv2.imread(str(frame)))
    finally:
        writer.release()
    return path


def write_sequence(folder: str | os.PathLike, data: SynthData, render) -> dict:
    """Write the whole sequence into `folder` (normally a temporary folder; see atomic_dir).

    Args:
        render: callable(RenderSpec, folder, progress=None) -> timings dict, i.e.
            scene.render_synth.render_sequence (bpy).
    Returns:
        the synth.json content.
    """
    folder = Path(folder)
    write_ground_truth(folder, data)
    tic = time.perf_counter()
    timings = render(data.render, folder)
    render_seconds = time.perf_counter() - tic
    encode_video(folder, data.config.fps)
    config = asdict(data.config)
    info = {"format": "d3human-synth", "version": 1, "config": config,
            "noise": {"kind": data.config.motion_noise, **asdict(noise_spec(
                data.config.motion_noise, data.config.noise, data.config.noise_scale))},
            "stats": data.stats, "render": {**timings, "total_seconds": render_seconds}}
    write_json(folder / "synth.json", json.loads(json.dumps(info, default=float)))
    return info
