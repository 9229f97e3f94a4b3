"""Alignments of a result to the ground truth before it is scored.

- `d3human eval --align` (similarity) estimates one scale, rotation and translation per
  sequence on frame 0 by ICP and applies it to every frame: for a result in a world of its
  own (`prepare`'s camera-centred one), whose placement and size are not the truth's.
- `d3human eval --align depth` estimates one scale for the whole clip about each frame's
  camera centre. A pinhole camera draws the same image of a scene scaled about its centre,
  so from one camera a reconstruction's size and its distance are known only together: this
  is the one degree of freedom the images leave open, and the alignment removes that and
  nothing else (every frame's motion, pose and shape are scored as they are).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.proximity import MeshProximity, sample_surface


@dataclass(frozen=True)
class Similarity:
    """x -> scale * rotation @ x + translation.  rotation: (3, 3), translation: (3,) metres."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    @staticmethod
    def identity() -> "Similarity":
        return Similarity(1.0, np.eye(3), np.zeros(3))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(P, 3) -> (P, 3) float64."""
        return self.scale * np.asarray(points, np.float64) @ self.rotation.T + self.translation

    def compose(self, inner: "Similarity") -> "Similarity":
        """self after inner."""
        return Similarity(self.scale * inner.scale, self.rotation @ inner.rotation,
                          self.apply(inner.translation))

    def to_json(self) -> dict:
        return {"scale": self.scale, "rotation": self.rotation.tolist(),
                "translation": self.translation.tolist()}


def umeyama(source: np.ndarray, target: np.ndarray, with_scale: bool = True) -> Similarity:
    """Least-squares similarity mapping source points onto target points (Umeyama 1991).

    Args:
        source, target: (P, 3) float, corresponding points.
    """
    mu_s, mu_t = source.mean(0), target.mean(0)
    xs, xt = source - mu_s, target - mu_t
    cov = xt.T @ xs / len(source)
    u, sing, vt = np.linalg.svd(cov)
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1.0
    rotation = u @ np.diag(d) @ vt
    var_s = (xs ** 2).sum() / len(source)
    scale = float((sing * d).sum() / var_s) if with_scale and var_s > 0 else 1.0
    return Similarity(scale, rotation, mu_t - scale * rotation @ mu_s)


def _matched_moments(source: np.ndarray, target: np.ndarray) -> Similarity:
    """No rotation; the scale and translation that match centroids and RMS radii."""
    mu_s, mu_t = source.mean(0), target.mean(0)
    radius_s = np.sqrt(((source - mu_s) ** 2).sum(1).mean())
    radius_t = np.sqrt(((target - mu_t) ** 2).sum(1).mean())
    scale = float(radius_t / radius_s) if radius_s > 0 else 1.0
    return Similarity(scale, np.eye(3), mu_t - scale * mu_s)


def icp_similarity(source_verts: np.ndarray, source_faces: np.ndarray,
                   target: MeshProximity, samples: int = 20_000, iterations: int = 100,
                   seed: int = 0, trim: float = 0.9) -> Similarity:
    """Align a source mesh to a target surface by point-to-surface ICP with scale.

    ICP starts from matched area-weighted centroids and sizes (RMS distance to the centroid),
    so a result in its own world (e.g. `prepare`'s camera-centred one, metres away and a
    different size) is brought near before closest points are trusted; from the identity,
    ICP there collapses onto a small part of the target. Each iteration matches source
    samples to their closest target points, drops the worst (1 - trim) fraction (parts the
    target does not have), and solves Umeyama.
    Args:
        source_verts: (V, 3) float, metres; source_faces: (F, 3) int.
        target: proximity index of the ground-truth surface.
    Returns:
        the transform taking the source onto the target.
    """
    rng = np.random.default_rng(seed)
    points, _ = sample_surface(source_verts, source_faces, samples, rng)
    target_points, _ = sample_surface(target.verts, target.faces, samples, rng)
    total = _matched_moments(points, target_points)
    moved = total.apply(points)
    for _ in range(iterations):
        near = target.query(moved)
        keep = near.distance <= np.quantile(near.distance, trim)
        step = umeyama(moved[keep], near.point[keep])
        total = step.compose(total)
        moved = total.apply(points)
        if abs(step.scale - 1.0) < 1e-7 and np.linalg.norm(step.translation) < 1e-7 \
                and np.abs(step.rotation - np.eye(3)).max() < 1e-7:
            break
    return total


def camera_ray_scale(sources: list[np.ndarray], targets: list[MeshProximity],
                     centres: np.ndarray, iterations: int = 100, trim: float = 0.9) -> float:
    """One scale s for a whole clip, about each frame's camera centre: x -> c_t + s (x - c_t).

    Point-to-surface ICP on s alone, over all frames at once: each iteration matches the
    scaled points to their closest target points, drops each frame's worst (1 - trim)
    fraction, and solves the least-squares s in closed form.
    Args:
        sources: per frame, (P_t, 3) points sampled on the result (metres, world).
        targets: per frame, the proximity index of the true surface.
        centres: (N, 3) camera centres (world) of the N frames.
    """
    if not (len(sources) == len(targets) == len(centres)) or not sources:
        raise ValueError(f"need one camera centre and one target per source frame, got "
                         f"{len(sources)}, {len(targets)} and {len(centres)}")
    rays = [np.asarray(x, np.float64) - c for x, c in zip(sources, centres)]
    scale = 1.0
    for _ in range(iterations):
        num = den = 0.0
        for ray, target, centre in zip(rays, targets, centres):
            near = target.query(centre + scale * ray)
            keep = near.distance <= np.quantile(near.distance, trim)
            num += float(np.sum(ray[keep] * (near.point[keep] - centre)))
            den += float(np.sum(ray[keep] ** 2))
        step, scale = num / den - scale, num / den
        if abs(step) < 1e-8:
            break
    return scale


def scaled_about(centre: np.ndarray, scale: float) -> Similarity:
    """x -> centre + scale (x - centre)."""
    centre = np.asarray(centre, np.float64)
    return Similarity(float(scale), np.eye(3), (1.0 - scale) * centre)
