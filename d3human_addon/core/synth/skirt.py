"""A skirt piece (registry.SkirtSpec), e.g. the dress: a tube flaring below the hips.

It starts under the arms (a strapless dress) or at the waist (a skirt).

It is lofted rather than cut from the body, because a skirt spans the gap between the legs.
Each ring is the convex hull of the body's cross-section at its height (arms left out),
expressed as a radius per angle about a vertical axis through the pelvis, plus the ease;
below the hips the radius grows at least linearly (the flare) and vertical flutes deepen
towards the hem. A surface r(theta, z) over a cylinder cannot intersect itself.
"""

from __future__ import annotations

import numpy as np

from ..geometry.proximity import MeshProximity
from .registry import SkirtSpec
from .rig import ARM_BONES, BodyRig, push_outside

RING_SPACING = 0.012       # metres between rings
ANGLES = 128               # vertices per ring


def _hull_radius(points: np.ndarray, theta: np.ndarray, directions: int = 256) -> np.ndarray:
    """Radius, per angle theta, of the convex hull of 2D points about the origin.

    The hull is the intersection of half-planes x . u(phi) <= h(phi) (h the support
    function); along direction theta it ends at min over phi of h(phi) / cos(phi - theta).
    Args:
        points: (P, 2), the origin inside their hull.  theta: (T,) radians.
    Returns:
        (T,) float64 metres.
    """
    phi = np.linspace(0.0, 2.0 * np.pi, directions, endpoint=False)
    u = np.stack([np.cos(phi), np.sin(phi)], 1)
    support = (points @ u.T).max(axis=0)                       # (directions,)
    cos = np.cos(phi[None, :] - theta[:, None])
    ratio = np.where(cos > 1e-3, support[None, :] / np.maximum(cos, 1e-3), np.inf)
    return ratio.min(axis=1)


def _circular_smooth(values: np.ndarray, iterations: int, axis: int) -> np.ndarray:
    for _ in range(iterations):
        values = 0.5 * values + 0.25 * (np.roll(values, 1, axis) + np.roll(values, -1, axis))
    return values


def _smooth_rows(values: np.ndarray, iterations: int) -> np.ndarray:
    for _ in range(iterations):
        padded = np.concatenate([values[:1], values, values[-1:]])
        values = 0.5 * values + 0.25 * (padded[:-2] + padded[2:])
    return values


def hip_and_hem_heights(rig: BodyRig, spec: SkirtSpec) -> tuple[float, float]:
    """(hip, bottom) heights of the skirt, metres, from the body's joints."""
    hip = rig.joint("upperleg01.L")[2] - spec.hip_below_hip_joint
    bottom = rig.joint("lowerleg01.L")[2] + spec.hem_above_knee
    return float(hip), float(bottom)


def skirt_heights(rig: BodyRig, spec: SkirtSpec, waist: float) -> tuple[float, float, float]:
    """(top, hip, bottom) heights of the skirt, metres, from the body's joints.

    waist: the height of the garment's waistband (garments.waist_height), the top of a
    skirt whose spec has no top_below_shoulder.
    """
    top = (waist if spec.top_below_shoulder is None
           else rig.joint("upperarm01.L")[2] - spec.top_below_shoulder)
    return (float(top),) + hip_and_hem_heights(rig, spec)


def build_skirt(rig: BodyRig, body: MeshProximity, spec: SkirtSpec,
                rng: np.random.Generator, waist: float) -> tuple[np.ndarray, np.ndarray]:
    """The skirt surface in canonical space: verts (G, 3) float64, faces (F, 3) int64.

    waist: see skirt_heights.
    """
    top, hip, bottom = skirt_heights(rig, spec, waist)
    rings = int(np.ceil((top - bottom) / RING_SPACING)) + 1
    z = np.linspace(top, bottom, rings)
    theta = np.linspace(0.0, 2.0 * np.pi, ANGLES, endpoint=False)
    centre = rig.joint("root")[:2]
    torso = rig.group_weight(ARM_BONES, None) < 0.3
    pts = rig.verts[torso]

    radius = np.zeros((rings, ANGLES))
    for i, zi in enumerate(z):
        near = np.abs(pts[:, 2] - zi) < 0.6 * RING_SPACING + 0.004
        radius[i] = _hull_radius(pts[near, :2] - centre, theta)
    radius = _smooth_rows(_circular_smooth(radius, 4, axis=1), 2)
    below = np.clip((hip - z) / max(hip - bottom, 1e-6), 0.0, 1.0)
    above = np.clip((top - z) / max(top - hip, 1e-6), 0.0, 1.0)
    taper = np.where(z > hip, above, 1.0)[:, None]
    radius += spec.top_ease + (spec.hip_ease - spec.top_ease) * taper
    hip_ring = radius[np.argmin(np.abs(z - hip))]
    drop = np.clip(hip - z, 0, None)[:, None]
    flare = hip_ring[None, :] + np.tan(np.radians(spec.flare_deg)) * drop
    radius = np.where((z < hip)[:, None], np.maximum(radius, flare), radius)
    radius = _smooth_rows(radius, 3)
    phase = rng.uniform(0, 2 * np.pi)
    wave = (1 + np.sin(spec.flutes * theta + phase))[None]
    radius += spec.flute_depth * below[:, None] ** 1.5 * 0.5 * wave

    verts = np.stack([centre[0] + radius * np.cos(theta)[None],
                      centre[1] + radius * np.sin(theta)[None],
                      np.broadcast_to(z[:, None], radius.shape)], -1).reshape(-1, 3)
    ring = np.arange(rings - 1)[:, None] * ANGLES
    j = np.arange(ANGLES)[None, :]
    a, d = ring + j, ring + (j + 1) % ANGLES
    b, c = a + ANGLES, d + ANGLES
    # Rings run downwards and angles counter-clockwise seen from above: (a, b, c) faces out.
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                            np.stack([a, c, d], -1).reshape(-1, 3)]).astype(np.int64)
    return push_outside(verts, body, 0.008), faces
