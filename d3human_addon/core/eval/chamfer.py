"""Chamfer distance between two surfaces from uniform surface samples.

Definition used throughout the project (and printed by `d3human eval`):
- draw `samples` area-uniform points on each surface (seeded);
- accuracy: mean distance from the result's samples to the ground-truth *surface*;
  completeness: mean distance from the ground truth's samples to the result's surface;
- Chamfer = (accuracy + completeness) / 2, in millimetres;
- p90 = the mean of the two directions' 90th percentiles, in millimetres;
- normal consistency = mean over both directions of |n_sample . n_closest_triangle|.

Distances go to the closest point on the other surface, not to its nearest sample, so
identical surfaces score 0 whatever their sampling or triangulation (sample-to-sample
distances would carry a floor of about half the sample spacing, ~2 mm for 100k samples on
a body).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.mesh import concat_meshes
from ..geometry.proximity import MeshProximity, sample_surface

DEFAULT_SAMPLES = 100_000


@dataclass(frozen=True)
class Surface:
    """A triangle mesh with its proximity index, built once and queried many times.

    verts: (V, 3) float64, metres.  faces: (F, 3) int64.
    """

    verts: np.ndarray
    faces: np.ndarray
    proximity: MeshProximity

    @staticmethod
    def of(verts: np.ndarray, faces: np.ndarray) -> "Surface":
        verts = np.asarray(verts, np.float64)
        faces = np.asarray(faces, np.int64)
        return Surface(verts, faces, MeshProximity(verts, faces))

    @staticmethod
    def union(*surfaces: "Surface") -> "Surface":
        """One surface holding all the triangles of `surfaces` (e.g. cloth + body)."""
        return Surface.of(*concat_meshes([(s.verts, s.faces) for s in surfaces]))


@dataclass(frozen=True)
class ChamferResult:
    """Metrics of one surface pair; distances in millimetres."""

    cd_mm: float
    accuracy_mm: float
    completeness_mm: float
    p90_mm: float
    normal_consistency: float


def chamfer(result: Surface, truth: Surface, samples: int = DEFAULT_SAMPLES,
            seed: int = 0) -> ChamferResult:
    """Symmetric Chamfer metrics of `result` against `truth` (see the module docstring).

    Args:
        result, truth: surfaces in the same frame, metres.
        samples: points drawn on each surface.
        seed: seeds the sampling (the same seed gives the same numbers).
    """
    rng = np.random.default_rng(seed)
    points_r, normals_r = sample_surface(result.verts, result.faces, samples, rng)
    points_t, normals_t = sample_surface(truth.verts, truth.faces, samples, rng)
    near_r = truth.proximity.query(points_r)
    near_t = result.proximity.query(points_t)
    nc_r = np.abs(np.einsum("ij,ij->i", normals_r, truth.proximity.normals[near_r.face])).mean()
    nc_t = np.abs(np.einsum("ij,ij->i", normals_t, result.proximity.normals[near_t.face])).mean()
    accuracy = 1000.0 * near_r.distance.mean()
    completeness = 1000.0 * near_t.distance.mean()
    p90 = 500.0 * (np.percentile(near_r.distance, 90) + np.percentile(near_t.distance, 90))
    return ChamferResult(cd_mm=float(0.5 * (accuracy + completeness)),
                         accuracy_mm=float(accuracy), completeness_mm=float(completeness),
                         p90_mm=float(p90), normal_consistency=float(0.5 * (nc_r + nc_t)))
