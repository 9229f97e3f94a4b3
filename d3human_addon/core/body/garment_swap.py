"""Put the garment of reconstruction A on the body of reconstruction B.

Both were made with the same body model, so the body model's canonical surfaces for A's
shape and B's shape share their triangles: a garment vertex is attached to its nearest
point on A's canonical body (triangle, barycentrics, and the offset in that triangle's
local frame) and re-attached at the same place on B's. The garment is then pushed out of
B's reconstructed body to a clearance, the push smoothed over the garment so it stays a
garment, and finally re-skinned to B's skeleton.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.proximity import TriangleProximity
from ..geometry.sdf import MeshSDF
from .skin_transfer import transfer_skin_weights


@dataclass(frozen=True)
class SwappedGarment:
    """verts (V, 3) float64 canonical space of B, metres; faces (F, 3) int64;
    weights (V, J) float32 over B's bones."""

    verts: np.ndarray
    faces: np.ndarray
    weights: np.ndarray


def _triangle_frames(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3, 3) orthonormal frames per triangle: rows are edge direction, bitangent,
    normal."""
    a, b, c = (verts[faces[:, k]] for k in range(3))
    t = b - a
    n = np.cross(b - a, c - a)
    t /= np.linalg.norm(t, axis=1, keepdims=True).clip(1e-12)
    n /= np.linalg.norm(n, axis=1, keepdims=True).clip(1e-12)
    return np.stack([t, np.cross(n, t), n], axis=1)


def transfer_through_body(points: np.ndarray, body_a: np.ndarray, body_b: np.ndarray,
                          faces: np.ndarray) -> np.ndarray:
    """Move (P, 3) points that sit around body A to the same place around body B.

    body_a, body_b: (V, 3) canonical vertices of the same topology `faces` (F, 3).
    """
    near = TriangleProximity(body_a, faces).query(points)
    frames_a = _triangle_frames(body_a, faces)[near.face]
    frames_b = _triangle_frames(body_b, faces)[near.face]
    local = np.einsum("pij,pj->pi", frames_a, points - near.point)
    anchor_b = np.einsum("pk,pkj->pj", near.bary, body_b[faces[near.face]])
    return anchor_b + np.einsum("pji,pj->pi", frames_b, local)


def _edges(faces: np.ndarray) -> np.ndarray:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def resolve_collisions(verts: np.ndarray, faces: np.ndarray, body: MeshSDF,
                       clearance: float = 0.005, iterations: int = 8,
                       smoothing: int = 5) -> np.ndarray:
    """Push garment vertices out of `body` until each is at least `clearance` outside.

    Each round moves the offending vertices along the outward direction to the clearance,
    then diffuses the displacement over the garment's edges so neighbours follow
    (no dents); the last round pushes without smoothing, so the bound holds exactly.
    """
    verts = np.array(verts, dtype=np.float64)
    edges = _edges(faces)
    for round_ in range(iterations):
        sdf, closest = body.query(verts)
        inside = sdf < clearance
        if not inside.any():
            break
        direction = np.where((sdf >= 0)[:, None], verts - closest, closest - verts)
        direction /= np.linalg.norm(direction, axis=1, keepdims=True).clip(1e-12)
        push = np.where(inside[:, None], direction * (clearance - sdf)[:, None], 0.0)
        if round_ < iterations - 1:
            for _ in range(smoothing):
                total = np.zeros_like(push)
                count = np.zeros(len(push))
                for i, j in ((0, 1), (1, 0)):
                    np.add.at(total, edges[:, i], push[edges[:, j]])
                    np.add.at(count, edges[:, i], 1.0)
                neighbour = total / count.clip(1)[:, None]
                # Keep the larger push: smoothing spreads it, never cancels it.
                larger = np.linalg.norm(neighbour, axis=1) > np.linalg.norm(push, axis=1)
                push = np.where(larger[:, None], 0.5 * (push + neighbour), push)
        verts += push
    return verts


def swap_garment(garment_verts: np.ndarray, garment_faces: np.ndarray,
                 model_body_a: np.ndarray, model_body_b: np.ndarray, model_faces: np.ndarray,
                 body_b_verts: np.ndarray, body_b_faces: np.ndarray,
                 body_b_weights: np.ndarray, clearance: float = 0.005) -> SwappedGarment:
    """A's garment (canonical, around A's body) fitted to B.

    Args:
        garment_verts (V, 3), garment_faces (F, 3): A's garment template, canonical.
        model_body_a, model_body_b (Vm, 3): the body model's canonical surface for A's and
            B's shape; model_faces (Fm, 3) their shared (outer skin) triangles.
        body_b_verts, body_b_faces, body_b_weights: B's body template and its weights (the
            surface the garment must not enter, and the source of the new weights).
    """
    moved = transfer_through_body(np.asarray(garment_verts, np.float64),
                                  np.asarray(model_body_a, np.float64),
                                  np.asarray(model_body_b, np.float64),
                                  np.asarray(model_faces, np.int64))
    verts = resolve_collisions(moved, garment_faces, MeshSDF(body_b_verts, body_b_faces),
                               clearance)
    weights = transfer_skin_weights(verts, garment_faces, body_b_verts, body_b_faces,
                                    body_b_weights)
    return SwappedGarment(verts, np.asarray(garment_faces, np.int64),
                          np.asarray(weights, np.float32))


def swap_between_results(result_a, result_b, clearance: float = 0.005) -> SwappedGarment:
    """A's garment on B's body, for two `core.io.result.ResultFolder`s."""
    import torch

    from ..errors import InputError
    from . import load_body_model

    if result_a.body_model != result_b.body_model:
        raise InputError(f"{result_a.path} uses {result_a.body_model}, {result_b.path} uses "
                         f"{result_b.body_model}: a garment moves only between reconstructions "
                         "made with the same body model")
    body = load_body_model(result_a.body_model)
    with torch.no_grad():
        canon_a, _ = body.canonical(torch.from_numpy(result_a.shape))
        canon_b, _ = body.canonical(torch.from_numpy(result_b.shape))
    return swap_garment(result_a.cloth_verts, result_a.cloth_faces, canon_a.double().numpy(),
                        canon_b.double().numpy(), body.shell_faces().numpy(),
                        result_b.body_verts, result_b.body_faces, result_b.body_weights,
                        clearance)
