"""Skinning weights of the synthetic garments, and posing them frame by frame.

Weights come from the closest point of the canonical body (barycentric), smoothed over the
garment surface (DESIGN.md section 4, "Skinning"); a skirt piece's are also blended towards
the root below the hips, so it hangs between the legs instead of splitting with them. After
skinning, cloth that a bent limb pushed into the body is moved back out (a stand-in for
collision handling), so the ground truth never has cloth inside skin.
"""

from __future__ import annotations

import numpy as np

from ..geometry.proximity import MeshProximity
from . import meshops
from .garments import Garment
from .registry import GARMENTS, SkirtSpec
from .rig import BodyRig
from .skirt import hip_and_hem_heights

EXTRA_SMOOTHING = 10       # Laplacian rounds after the transfer
POSED_CLEARANCE = 0.003    # metres, cloth kept at least this far outside the posed body


def garment_weights(garment: Garment, rig: BodyRig) -> np.ndarray:
    """Skinning weights (G, J) float64, rows summing to 1, for a garment of `build_garment`.

    `core.body.skin_transfer.transfer_skin_weights` (closest body point, then smoothed over
    the garment), smoothed EXTRA_SMOOTHING more rounds; on a skirt piece the weights are then
    blended towards the root below the hips, up to its SkirtSpec.root_blend at the hem.
    """
    from ..body.skin_transfer import transfer_skin_weights

    weights = transfer_skin_weights(garment.verts, garment.faces, rig.verts, rig.outer_faces,
                                     rig.weights).double().cpu().numpy()
    # Where the cloth bridges a crease (armpit, crotch), neighbouring vertices find their
    # closest body points on different limbs; a few rounds of smoothing over the garment
    # spread that jump, otherwise a raised arm stretches single edges several times over.
    weights = meshops.smooth(weights, meshops.smoothing_operator(garment.faces, len(weights)),
                             EXTRA_SMOOTHING)
    root = np.zeros(weights.shape[1])
    root[rig.bone_labels.index("root")] = 1.0
    for k, piece in enumerate(GARMENTS[garment.name].pieces):
        if not isinstance(piece.shape, SkirtSpec):
            continue
        hip, bottom = hip_and_hem_heights(rig, piece.shape)
        below = np.clip((hip - garment.verts[:, 2]) / (hip - bottom), 0.0, 1.0)
        blend = np.where(garment.pieces == k, piece.shape.root_blend * below, 0.0)
        weights = (1.0 - blend[:, None]) * weights + blend[:, None] * root[None]
    weights = np.clip(weights, 0.0, None)
    return weights / weights.sum(axis=1, keepdims=True)


def resolve_collisions(cloth: np.ndarray, body_verts: np.ndarray, body_faces: np.ndarray,
                       clearance: float = POSED_CLEARANCE, rounds: int = 1,
                       faces: np.ndarray | None = None) -> np.ndarray:
    """Push posed cloth vertices out of the posed body, then relax the pushed region.

    Args:
        cloth: (G, 3) posed garment vertices.  body_verts: (V, 3) posed body.
        faces: garment faces; when given, displacements are smoothed a little so that a
            pushed patch stays a smooth bulge rather than a spike.
    Returns:
        (G, 3) float64.
    """
    body = MeshProximity(body_verts, body_faces)
    moved = np.asarray(cloth, np.float64)
    op = meshops.smoothing_operator(faces, len(moved)) if faces is not None else None
    for _ in range(rounds):
        pushed = _push(moved, body, clearance)
        if op is not None:
            delta = meshops.smooth(pushed - moved, op, 4, 0.5)
            pushed = _push(moved + delta, body, clearance)
        moved = pushed
    return moved


def _push(points, body: MeshProximity, clearance: float) -> np.ndarray:
    signed, _, direction = body.signed_distance(points)
    deficit = np.where(signed < clearance, clearance - signed, 0.0)
    return points + deficit[:, None] * direction
