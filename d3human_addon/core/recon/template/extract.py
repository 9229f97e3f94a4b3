"""From the optimized field to the two templates: split, region aggregation, body completion,
skinning weights.

    templates = extract_templates(field, grid, body, settings, band, views)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from ...body.skin_transfer import transfer_skin_weights
from ...errors import OptimizationError
from ...geometry.completion import complete_body, push_outside
from ...geometry.hmsdf import BODY, CLOTH, split_by_hmsdf
from ...geometry.mesh import face_adjacency, face_areas, is_manifold, is_watertight
from ...geometry.regions import (aggregate_regions, boundary_loops, connected_components,
                                 fill_loops, stray_openings)
from ...geometry.sdf import MeshSDF
from ...geometry.tetgrid import TetGrid
from .field import ClothedField
from .settings import ExtractSettings


@dataclass(frozen=True)
class Templates:
    """Canonical templates (metres, float32 verts, int32 faces) and their skinning.

    cloth_*: open garment mesh; body_*: watertight manifold body; body_visible (Fb,) bool faces
    from the reconstructed visible body; *_weights (V, J) float32 rows summing to 1;
    stats: counts and checks for result.json.
    """

    cloth_verts: np.ndarray
    cloth_faces: np.ndarray
    body_verts: np.ndarray
    body_faces: np.ndarray
    body_visible: np.ndarray
    cloth_weights: np.ndarray
    body_weights: np.ndarray
    stats: dict


def expected_components(faces: np.ndarray, verts: np.ndarray, labels: np.ndarray,
                        label: int, fixed: int, min_fraction: float) -> int:
    """How many connected parts of `label` to keep.

    `fixed` > 0 is used as is; 0 derives it: the parts holding at least `min_fraction` of the
    label's area (noise fragments are far smaller than a garment, a limb or the head).
    """
    if fixed > 0:
        return fixed
    count, comp = connected_components(faces, labels == label)
    if count == 0:
        return 0
    area = np.bincount(comp[comp >= 0], weights=face_areas(verts, faces)[comp >= 0],
                       minlength=count)
    return max(1, int((area >= min_fraction * area.sum()).sum()))


def smooth_labels(faces: np.ndarray, labels: np.ndarray, iterations: int = 3) -> np.ndarray:
    """Majority vote of the edge neighbours, repeated: a face whose neighbours mostly carry
    the other label takes it. Straightens the stair-stepped cut of a coarse grid and removes
    one-face spikes and pinches (vertices where two cut lines touch).

    Args:
        faces: (F, 3) int; labels: (F,) int (BODY / CLOTH).
    Returns:
        (F,) int new labels.
    """
    pairs = face_adjacency(faces)
    f = np.concatenate([pairs[:, 0], pairs[:, 1]])
    g = np.concatenate([pairs[:, 1], pairs[:, 0]])
    labels = labels.copy()
    for _ in range(iterations):
        other = np.bincount(f, weights=labels[g] != labels[f], minlength=len(labels))
        flip = other >= 2
        if not flip.any():
            break
        labels[flip] = np.where(labels[flip] == CLOTH, BODY, CLOTH)
    return labels


def largest_component(faces: torch.Tensor) -> torch.Tensor:
    """The faces of the largest edge-connected component: drops floaters (small closed
    surfaces the per-vertex SDF leaves in the band), which are not part of the person."""
    count, comp = connected_components(faces)
    if count <= 1:
        return faces
    keep = torch.from_numpy(comp == np.bincount(comp).argmax()).to(faces.device)
    return faces[keep]


@dataclass(frozen=True)
class FittedBody:
    """The fitted body model in canonical space: verts (V, 3) float32 metres, shell_faces
    (F, 3) int (its largest closed surface), weights (V, J) float32 torch CPU, sdf a
    MeshSDF of that surface."""

    verts: np.ndarray
    shell_faces: np.ndarray
    weights: torch.Tensor
    sdf: MeshSDF


def grow_faces(faces: np.ndarray, chosen: np.ndarray, rings: int) -> np.ndarray:
    """(F,) bool: `chosen` faces and those within `rings` edge neighbours of them."""
    if rings <= 0 or not chosen.any():
        return chosen
    pairs = face_adjacency(faces)
    grown = chosen.copy()
    for _ in range(rings):
        reached = grown[pairs[:, 0]] | grown[pairs[:, 1]]
        grown[pairs[reached].reshape(-1)] = True
    return grown


def extract_templates(field: ClothedField, grid: TetGrid, body: FittedBody,
                      settings: ExtractSettings, band: float,
                      views: Callable | None = None) -> Templates:
    """The clothing and completed body of an optimized `field` on `grid`.

    Args:
        field, grid: the optimized fields and their tet grid.
        body: the fitted body model the completion and the skinning weights come from.
        settings: the profile's extraction settings.
        band: distance (metres) within which the body SDF is evaluated exactly.
        views: `views(surface, faces)` -> (F,) int, in how many frames each of the surface's
            `faces` is seen on the person; used when `settings.seen_frames` > 0: body faces
            seen in fewer frames (after growing the seen ones by `seen_rings`) are completed
            from the body model.
    """
    ex = settings
    with torch.no_grad():
        surf = field.surface()
        faces_kept = largest_component(surf.faces)
        split = split_by_hmsdf(surf.verts, faces_kept, surf.hm)
        verts = split.verts.cpu().numpy()
        faces = split.faces.cpu().numpy()
        labels = split.face_labels.cpu().numpy()
        expected = {label: expected_components(faces, verts, labels, label, fixed,
                                               ex.min_fraction)
                    for label, fixed in ((BODY, ex.body_components),
                                         (CLOTH, ex.cloth_components))}
        labels = aggregate_regions(verts, faces, smooth_labels(faces, labels), expected,
                                   size="area")
        if not (labels == CLOTH).any():
            raise OptimizationError("no clothing was reconstructed: the clothing labels "
                                    "(mask value 2) never won over the body labels")
        cloth_v, cloth_f, cloth_idx = split.cloth(torch.from_numpy(labels))
        cloth_v, cloth_f = cloth_v.cpu().numpy(), cloth_f.cpu().numpy()
        stray = stray_openings(verts, faces, labels, CLOTH, BODY, ex.fill_holes) \
            if ex.fill_holes > 0 else []
        in_cloth = np.full(len(verts), -1, dtype=np.int64)
        in_cloth[cloth_idx.cpu().numpy()] = np.arange(len(cloth_idx))
        cloth_v, cloth_f = fill_loops(cloth_v, cloth_f, [in_cloth[loop] for loop in stray])
        seen = None
        if views is not None and ex.seen_frames > 0:
            counts = views(surf, faces_kept)[split.face_parent.cpu().numpy()]
            seen = grow_faces(faces, counts >= ex.seen_frames, ex.seen_rings)
        positions = field.positions()
        done = complete_body(grid, positions, verts, faces, labels == CLOTH,
                             body.sdf(positions.cpu(), band=band), ex.clearance,
                             ex.visible_depth, ex.seam_width, seen, ex.tight_gap)
        cloth_v, pushed, largest_push = push_outside(cloth_v, done, 0.5 * ex.clearance)
    cloth_w = transfer_skin_weights(cloth_v, cloth_f, body.verts, body.shell_faces,
                                    body.weights).numpy()
    body_w = transfer_skin_weights(done.verts, done.faces, body.verts, body.shell_faces,
                                   body.weights).numpy()
    stats = {
        "expected_components": {"body": expected[BODY], "cloth": expected[CLOTH]},
        "cloth": {"verts": int(len(cloth_v)), "faces": int(len(cloth_f)),
                  "pushed_out_of_body": pushed,
                  "largest_push_mm": round(1000.0 * largest_push, 2),
                  "boundary_loops": len(boundary_loops(cloth_f)),
                  "filled_holes": len(stray),
                  "manifold": bool(is_manifold(cloth_f, allow_boundary=True))},
        "body": {"verts": int(len(done.verts)), "faces": int(len(done.faces)),
                 "unseen_faces": 0 if seen is None else int((~seen & (labels != CLOTH)).sum()),
                 "visible_faces": int(done.visible.sum()),
                 "watertight": bool(is_watertight(done.faces)),
                 "manifold": bool(is_manifold(done.faces))},
    }
    return Templates(cloth_v.astype(np.float32), cloth_f.astype(np.int32), done.verts,
                     done.faces, done.visible, cloth_w, body_w, stats)
