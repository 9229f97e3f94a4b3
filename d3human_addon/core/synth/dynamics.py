"""`--dynamics sim`: loose garment pieces simulated with Blender's cloth solver.

`prepare` poses every piece by skinning. `simulate` then hands the pieces whose registry
entry declares a `PinSpec` to a cloth solver (scene/simulate_synth.py, bpy, passed in as
`run` because core never imports bpy) and puts the simulated positions back:

- the collider is the posed outer skin, one position per solver frame;
- the cloth starts from its skinned frame-0 shape (also its rest shape) and settles under
  gravity for `ClothSolver.settle_seconds` with the body held in the frame-0 pose;
- pinned vertices (weight from the distance to where the piece is held, `pin_weights`)
  follow the skinned piece; the rest swings, drapes and lags behind the body;
- the motion is sampled `subframes` times per sequence frame (the same procedural motion
  at a finer time step, exact at the sequence's frames), because the solver moves a
  collider linearly within a frame and the turn of a short sequence is tens of degrees a
  frame; the solver's `quality` sub-steps keep each step's body travel under a few mm;
- afterwards the exact signed distance to the posed body is measured; frames with cloth
  inside it get the skinned path's push-out (`skinning.resolve_collisions`), and the
  largest penetration before it is recorded in synth.json.

Tight pieces (no PinSpec) keep their skinned frames bit for bit. Times: Blender's cloth
advances one time unit per frame and scales gravity by 0.001, so a unit is sqrt(0.001) s
(31.6 ms) of physical time; each solver frame's speed multiplier makes it last 1/fps/subframes
seconds. The settings are documented in docs/synth.md ("Simulated cloth").
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from ..errors import D3HumanError, InputError
from ..garment_kinds import ClothPreset, garment_kind
from . import meshops
from .registry import GARMENTS, PinSpec
from .scene_spec import LABEL_CLOTH
from .skinning import resolve_collisions

SECONDS_PER_CLOTH_UNIT = math.sqrt(1e-3)


@dataclass(frozen=True)
class ClothSolver:
    """Solver settings of `--dynamics sim`, besides each piece's cloth kind (mass, stiffness).

    distance_min: the cloth's collision distance, metres.  body_thickness: the collider's
    outer thickness, metres; the solver keeps cloth `collision_distance` (their sum) off
    the skin.  friction: cloth-on-skin friction (Blender's collider default).
    collision_quality: Blender's collision passes per step.  collider_reach: body vertices
    within this many metres of the skinned piece (at some frame) make the collider.
    settle_seconds: settling before frame 0 with the body held in the frame-0 pose, in
    solver frames of `settle_frame_seconds`, `settle_quality` steps each, with Blender's
    strongest air damping (10) so the drape comes to rest instead of bouncing.
    max_subframe_move: body travel per solver frame (metres, vertices within `reach` of
    the piece), which sets the subframes per sequence frame.  max_substep_move: the same
    per solver step, which sets `quality` (at least `min_quality`).  pin_rim: metres of
    fully pinned cloth kept in the simulation as the free part's anchor; cloth pinned
    further in only follows the skin and is left out.
    """

    distance_min: float = 0.004
    body_thickness: float = 0.002
    friction: float = 5.0
    collision_quality: int = 2
    collider_reach: float = 0.2
    settle_seconds: float = 1.5
    settle_frame_seconds: float = 0.05
    settle_quality: int = 2
    settle_air_damping: float = 10.0
    max_subframe_move: float = 0.025
    max_substep_move: float = 0.008
    min_quality: int = 3
    pin_rim: float = 0.03
    reach: float = 0.05

    @property
    def collision_distance(self) -> float:
        return self.distance_min + self.body_thickness


@dataclass(frozen=True)
class SimPiece:
    """One simulated piece: its own cloth object (own cloth kind).

    name: the registry piece.  vertices: (C,) int64 indices into the garment's vertices.
    faces: (Fc, 3) int32 into `vertices`.  frames: (M, C, 3) float32 skinned positions per
    solver frame (pinned vertices follow them; frame 0 is the start and rest shape).
    pin_weights: (C,) float32 in [0, 1].  preset: the cloth kind's settings.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    frames: np.ndarray
    pin_weights: np.ndarray
    preset: ClothPreset


@dataclass(frozen=True)
class ClothSimSpec:
    """What scene/simulate_synth.py needs, plain numpy. Solver frame m is Blender frame m + 1.

    collider_faces: (Fb, 3) int32 into collider_frames' vertices: the part of the outer
    skin near the cloth.  collider_frames: (M, Vb, 3) float32, world, metres, at each
    solver frame.  pieces: the cloth.  settle_frames: S; the steps into solver frames 1..S
    settle (body still), those after follow the motion.  settle_speed, motion_speed:
    Blender's speed multiplier (time units per frame) of either phase.  settle_quality,
    quality: solver steps per frame of either phase.  output_frames: (N,) int64, the
    solver frames that are the sequence's frames.  subframes: solver frames per sequence
    frame.  solver: the settings.
    """

    collider_faces: np.ndarray
    collider_frames: np.ndarray
    pieces: tuple[SimPiece, ...]
    settle_frames: int
    settle_speed: float
    motion_speed: float
    settle_quality: int
    quality: int
    output_frames: np.ndarray
    subframes: int
    solver: ClothSolver


def top_loop_distance(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Distance along the mesh's edges from its highest boundary loop (mean Z), metres.

    Args:
        verts: (G, 3) float, canonical (Z up).  faces: (F, 3) int, one open piece.
    Returns:
        (G,) float64; inf where a vertex is not connected to that loop.
    """
    rim = meshops.boundary_edges(np.asarray(faces, np.int64))
    if len(rim) == 0:
        raise InputError("a simulated garment piece needs an open boundary to hang from")
    ids, inverse = np.unique(rim, return_inverse=True)
    inverse = inverse.reshape(-1, 2)
    graph = sp.coo_matrix((np.ones(len(rim)), (inverse[:, 0], inverse[:, 1])),
                          shape=(len(ids), len(ids)))
    _, loop = connected_components(graph, directed=False)
    heights = np.bincount(loop, weights=verts[ids, 2]) / np.bincount(loop)
    sources = ids[loop == int(np.argmax(heights))]
    edges = np.sort(np.asarray(faces, np.int64)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    edges = np.unique(edges, axis=0)
    length = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1)
    lengths = sp.coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(len(verts),) * 2)
    return dijkstra(lengths.tocsr(), directed=False, indices=sources, min_only=True)


def pin_weights(distance: np.ndarray, pin: PinSpec) -> np.ndarray:
    """Pin weight per vertex from `top_loop_distance`: 1 within pin.depth, a smoothstep to 0
    over pin.falloff. (G,) float64 in [0, 1]."""
    t = np.clip((pin.depth + pin.falloff - distance) / max(pin.falloff, 1e-9), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def piece_of_vertex(stats: dict) -> np.ndarray:
    """(G,) int64 piece id per garment vertex (the pieces are runs, synth.json order)."""
    counts = [piece["vertices"] for piece in stats["pieces"]]
    return np.repeat(np.arange(len(counts)), counts)


def _steps(body_frames: np.ndarray, cloth0: np.ndarray, solver: ClothSolver) -> tuple[int, int]:
    """(subframes per sequence frame, solver steps per solver frame) from the body's travel
    near the cloth."""
    from scipy.spatial import cKDTree

    if len(body_frames) < 2:
        return 1, solver.min_quality
    near, _ = cKDTree(cloth0).query(body_frames[0], distance_upper_bound=solver.reach)
    near = np.isfinite(near)
    travel = np.linalg.norm(np.diff(body_frames[:, near], axis=0), axis=-1)
    move = float(travel.max()) if travel.size else 0.0
    subframes = max(1, math.ceil(move / solver.max_subframe_move))
    quality = max(solver.min_quality, math.ceil(move / subframes / solver.max_substep_move))
    return subframes, quality


def _subframe_tracks(data, subframes: int, vertices: np.ndarray):
    """The body (L, V, 3) and skinned cloth vertices (L, C, 3) at L = (N-1)*subframes + 1
    evenly spaced times, float32, equal to data's arrays at every `subframes`-th one."""
    import torch

    from ..body import BodyModel, load_body_model
    from .motion import build_rotations
    from .sequence import _pose

    n = data.config.frames
    if subframes == 1:
        return data.body_frames, data.cloth_frames[:, vertices]
    body = load_body_model("anny")
    phenotype = np.asarray(data.stats["phenotype"], np.float64)
    rotations, offset = build_rotations(data.bone_labels, n * subframes, data.config.motion,
                                        GARMENTS[data.config.garment].leg_motion_scale,
                                        np.asarray(data.stats["leg_joints_m"]))
    count = (n - 1) * subframes + 1
    with torch.no_grad():
        pose = _pose(body, rotations[:count], offset[:count], phenotype)
        posed = body.forward(torch.as_tensor(phenotype, dtype=torch.float32), pose)
        cloth = BodyModel.skin(torch.from_numpy(data.canonical_cloth[vertices]),
                               torch.from_numpy(data.cloth_weights[vertices]),
                               posed.bone_transforms).numpy()
    body_frames = posed.verts.numpy().copy()
    drift = float(np.abs(body_frames[::subframes] - data.body_frames).max())
    if drift > 1e-4:  # the motion of prepare() is no longer build_rotations' alone
        raise D3HumanError(f"--dynamics sim: the sub-frame motion misses the sequence's "
                           f"frames by {drift * 1000:.2f} mm; it must be sampled from the "
                           "same motion as prepare()")
    # The skinned frames carry the push-out of prepare(); between frames it is interpolated.
    push = data.cloth_frames[:, vertices] - cloth[::subframes]
    j = np.arange(count)
    i0 = np.minimum(j // subframes, n - 1)
    i1 = np.minimum(i0 + 1, n - 1)
    a = ((j % subframes) / subframes).astype(np.float32)[:, None, None]
    cloth = cloth + (1.0 - a) * push[i0] + a * push[i1]
    body_frames[::subframes] = data.body_frames
    cloth[::subframes] = data.cloth_frames[:, vertices]
    return body_frames.astype(np.float32), cloth.astype(np.float32)


def _collider(body_frames: np.ndarray, shell: np.ndarray, cloth_frames: np.ndarray,
              reach: float) -> tuple[np.ndarray, np.ndarray]:
    """(vertex indices, faces into them) of the skin within `reach` of the cloth."""
    from scipy.spatial import cKDTree

    near = np.zeros(body_frames.shape[1], bool)
    for body, cloth in zip(body_frames, cloth_frames):
        distance, _ = cKDTree(cloth).query(body, distance_upper_bound=reach)
        near |= np.isfinite(distance)
    faces = shell[near[shell].any(axis=1)]
    used = np.unique(faces)
    return used, np.searchsorted(used, faces).astype(np.int32)


def build_sim_spec(data, shell: np.ndarray, solver: ClothSolver) -> ClothSimSpec | None:
    """The simulation of data's loose pieces, or None when every piece is tight.

    Args:
        data: a `sequence.SynthData` from `prepare`.  shell: (F, 3) int, the outer skin.
    """
    entry = GARMENTS[data.config.garment]
    piece_id = piece_of_vertex(data.stats)
    chosen = []
    for k, piece in enumerate(entry.pieces):
        if piece.pin is None:
            continue
        verts = np.flatnonzero(piece_id == k)
        faces = np.searchsorted(verts, data.cloth_faces[np.isin(data.cloth_faces[:, 0], verts)])
        distance = top_loop_distance(data.canonical_cloth[verts].astype(np.float64), faces)
        keep = distance >= piece.pin.depth - solver.pin_rim
        faces = faces[keep[faces].all(axis=1)]
        used = np.unique(faces)
        chosen.append((piece, verts[used], np.searchsorted(used, faces).astype(np.int32),
                       pin_weights(distance[used], piece.pin)))
    if not chosen:
        return None
    all_verts = np.concatenate([verts for _, verts, _, _ in chosen])
    subframes, quality = _steps(data.body_frames, data.cloth_frames[0, all_verts], solver)
    body_track, cloth_track = _subframe_tracks(data, subframes, all_verts)
    body_verts, collider_faces = _collider(data.body_frames, np.asarray(shell, np.int64),
                                           data.cloth_frames[:, all_verts],
                                           solver.collider_reach)
    settle = max(1, math.ceil(solver.settle_seconds / solver.settle_frame_seconds))

    def with_settling(track):
        return np.ascontiguousarray(np.concatenate([np.repeat(track[:1], settle, 0), track]))

    pieces, start = [], 0
    for piece, verts, faces, weights in chosen:
        pieces.append(SimPiece(piece.name, verts, faces,
                               with_settling(cloth_track[:, start:start + len(verts)]),
                               weights.astype(np.float32), garment_kind(piece.cloth_kind).cloth))
        start += len(verts)
    motion_seconds = 1.0 / (data.config.fps * subframes)
    return ClothSimSpec(collider_faces, with_settling(body_track[:, body_verts]), tuple(pieces),
                        settle, solver.settle_frame_seconds / SECONDS_PER_CLOTH_UNIT,
                        motion_seconds / SECONDS_PER_CLOTH_UNIT, solver.settle_quality, quality,
                        settle + subframes * np.arange(data.config.frames, dtype=np.int64),
                        subframes, solver)


def apply_simulation(data, spec: ClothSimSpec, simulated: list[np.ndarray], shell: np.ndarray,
                     seconds: float):
    """data with the simulated pieces' frames, pushed out of the body where they entered it,
    a camera reframed around them, and the simulation's figures in stats["dynamics"].

    Args:
        simulated: per spec piece, (N, C, 3) float positions at the sequence's frames.
        shell: (F, 3) int, the closed outer skin (exact signed distance, push-out).
        seconds: the simulation's wall time.
    """
    import torch

    from ..geometry.sdf import MeshSDF
    from ..render.camera import Camera, to_blender
    from .sequence import frame_camera

    cloth = data.cloth_frames.astype(np.float64)
    for piece, frames in zip(spec.pieces, simulated):
        cloth[:, piece.vertices] = frames
    moved = np.concatenate([piece.vertices for piece in spec.pieces])
    lowest, pushed_frames, push = np.inf, [], 0.0
    for i in range(len(cloth)):
        signed = MeshSDF(data.body_frames[i], shell)(cloth[i, moved])
        lowest = min(lowest, float(signed.min()))
        if signed.min() < 0.0:
            out = resolve_collisions(cloth[i], data.body_frames[i], shell,
                                     faces=data.cloth_faces)
            push = max(push, float(np.abs(out[moved] - cloth[i, moved]).max()))
            cloth[i, moved] = out[moved]
            pushed_frames.append(i)
    offset = np.linalg.norm(cloth[:, moved] - data.cloth_frames[:, moved], axis=-1)
    cloth = cloth.astype(np.float32)

    K, world_to_camera = frame_camera(np.concatenate([data.body_frames.reshape(-1, 3),
                                                      cloth.reshape(-1, 3)]),
                                      data.config.resolution, data.config.fov_deg)
    blender = to_blender(Camera(torch.from_numpy(K), torch.from_numpy(world_to_camera),
                                data.config.resolution, data.config.resolution))
    tracks = tuple(dataclasses.replace(t, frames=cloth) if t.label == LABEL_CLOTH else t
                   for t in data.render.tracks)
    render = dataclasses.replace(data.render, K=K, world_to_camera=world_to_camera,
                                 blender_camera=blender, tracks=tracks)
    stats = dict(data.stats)
    stats["dynamics"] = {
        "simulated_pieces": [piece.name for piece in spec.pieces],
        "simulated_vertices": int(len(moved)),
        "cloth_kinds": {p.name: asdict(p.preset) for p in spec.pieces},
        "solver": {**asdict(spec.solver), "collision_distance": spec.solver.collision_distance},
        "subframes": spec.subframes, "quality": spec.quality,
        "steps_per_frame": spec.subframes * spec.quality, "settle_frames": spec.settle_frames,
        "collider_faces": int(len(spec.collider_faces)),
        "max_penetration_m": max(0.0, -lowest), "min_body_distance_m": lowest,
        "pushed_frames": pushed_frames, "max_push_m": push,
        "mean_offset_from_skinned_m": float(offset.mean()),
        "max_offset_from_skinned_m": float(offset.max()),
        "simulate_seconds": seconds}
    return dataclasses.replace(data, cloth_frames=cloth, K=K, world_to_camera=world_to_camera,
                               render=render, stats=stats)


def simulate(data, run, solver: ClothSolver = ClothSolver()):
    """`--dynamics sim` on the result of `prepare`: a new SynthData (data is not changed).

    Args:
        data: `sequence.SynthData`.
        run: callable(ClothSimSpec) -> list of (N, C, 3) arrays, one per spec piece, i.e.
            scene.simulate_synth.simulate_cloth (bpy).
    Returns:
        SynthData; when every piece of the garment is tight, data's arrays unchanged and
        stats["dynamics"] naming no piece.
    """
    import torch

    from ..body.model import largest_component_faces

    shell = largest_component_faces(torch.from_numpy(data.body_faces.astype(np.int64))).numpy()
    spec = build_sim_spec(data, shell, solver)
    if spec is None:
        return dataclasses.replace(data, stats={**data.stats,
                                                "dynamics": {"simulated_pieces": []}})
    tic = time.perf_counter()
    simulated = run(spec)
    return apply_simulation(data, spec, simulated, shell, time.perf_counter() - tic)
