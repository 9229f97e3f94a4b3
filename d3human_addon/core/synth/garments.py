"""Procedural garments built over a canonical body, from their entries in registry.py.

A cut piece (top or bottom) is cut out of the body surface along smooth hem lines (the zero
level of a per-vertex field made from heights and from the arc length along the arm/leg
bones), then inflated by an ease (looser than the body, loosest at free hems), smoothed and
pushed out so that it bridges the armpits and crotch instead of folding into them, and given
procedural wrinkles. The result is an open surface (boundary loops at neck, sleeves or
armholes, waist, legs), outside the body by at least a clearance. A skirt piece is lofted
instead (skirt.py).

All coordinates are canonical (anny's rest A-pose): Z up, metres, facing -Y, left on +X.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..geometry.mesh import concat_meshes
from ..geometry.normals import vertex_normals
from ..geometry.proximity import MeshProximity
from . import meshops
from .registry import GARMENTS, CutSpec, SkirtSpec, StrapSpec, SynthGarment
from .rig import ARM_BONES, LEG_BONES, BodyRig, push_outside
from .skirt import build_skirt


@dataclass(frozen=True)
class Garment:
    """One garment (possibly several pieces) in canonical space.

    verts: (G, 3) float64 metres; faces: (Fg, 3) int64; pieces: (G,) int64 piece id per
    vertex (an index into the registry entry's pieces); name: the garment option it was
    built for (a key of registry.GARMENTS).
    """

    verts: np.ndarray
    faces: np.ndarray
    pieces: np.ndarray
    name: str


# A top's hem and a bottom's waistband overlap by this much, so no skin shows between them;
# the top is looser there than the waistband (which stays snug), so they never touch.
OVERLAP = 0.03
WAISTBAND_EASE = 0.007
# A top's lower hem sits this far above the root (pelvis) joint, at the hip bones.
HEM_ABOVE_PELVIS = 0.02


def chain_coordinate(points: np.ndarray, chain: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Arc length of each point's projection onto a bone polyline, in segments and metres.

    Args:
        points: (P, 3).  chain: polyline vertices, e.g. [shoulder, elbow, wrist].
    Returns:
        t: (P,) float64 in [0, len(chain) - 1], whole numbers at the joints;
        metres: (P,) float64 the same arc length in metres.
    """
    best = np.full(len(points), np.inf)
    t = np.zeros(len(points))
    metres = np.zeros(len(points))
    start = 0.0
    for k in range(len(chain) - 1):
        a, b = chain[k], chain[k + 1]
        seg = b - a
        length = float(np.linalg.norm(seg))
        u = np.clip((points - a) @ seg / length ** 2, 0.0, 1.0)
        dist = np.linalg.norm(points - (a + u[:, None] * seg), axis=1)
        closer = dist < best
        best = np.where(closer, dist, best)
        t = np.where(closer, k + u, t)
        metres = np.where(closer, start + u * length, metres)
        start += length
    return t, metres


def _segment_lengths(chain):
    return [float(np.linalg.norm(chain[k + 1] - chain[k])) for k in range(len(chain) - 1)]


def _limb_field(rig: BodyRig, bones: tuple[str, ...], chain_names: list[str], end: float,
                side: str) -> np.ndarray:
    """Signed distance (metres, along the limb) to a hem at fraction `end` of the chain;
    positive on the body side of the hem, +inf off the limb."""
    chain = [rig.joint(f"{name}.{side}") for name in chain_names]
    _, metres = chain_coordinate(rig.verts, chain)
    lengths = _segment_lengths(chain)
    whole = int(np.floor(end))
    hem = sum(lengths[:whole]) + (end - whole) * lengths[min(whole, len(lengths) - 1)]
    on_limb = rig.group_weight(bones, side) > 0.5
    return np.where(on_limb, hem - metres, np.inf)


def waist_height(rig: BodyRig, outfit_overlap: bool) -> float:
    """Height of a bottom's waistband (a cut bottom's or a skirt's), metres: at the hip bones,
    raised by OVERLAP to tuck under the hem of a top of the same garment."""
    return float(rig.joint("root")[2] + HEM_ABOVE_PELVIS + (OVERLAP if outfit_overlap else 0.0))


def _quadrant_field(across: np.ndarray, up: np.ndarray, corner: float) -> np.ndarray:
    """Distance (metres, in the (across, up) plane) to the region across > 0 and up > 0 with
    its corner rounded by `corner`: positive outside it, negative (down to -corner) inside."""
    return np.hypot(np.clip(corner - across, 0.0, None), np.clip(corner - up, 0.0, None)) - corner


def strap_fields(rig: BodyRig, straps: StrapSpec) -> list[np.ndarray]:
    """The fields of a sleeveless top (>= 0 on it): neck, neckline, armholes, arms.

    Seen from the front, the neck opening is the region nearer the midline than the straps'
    inner edge and above the neckline (lower at the front than at the back), the armholes
    the region beyond their outer edge and above the armhole line, both with rounded
    corners; the straps are what is left between them over the shoulders, up to the neck
    joint's height (the neck). Below the armhole line the arms (skinning weight of the arm
    bones above one half) are cut off; above it the shoulder's skin that the arm bones
    share stays under the straps.
    """
    x, y, z = rig.verts.T
    neck = rig.joint("neck01")
    shoulder = 0.5 * (abs(rig.joint("upperarm01.L")[0]) + abs(rig.joint("upperarm01.R")[0]))
    shoulder_z = 0.5 * (rig.joint("upperarm01.L")[2] + rig.joint("upperarm01.R")[2])
    side = np.abs(x - neck[0])
    # Front (-Y) to back over the shoulders: a smooth step across the neck joint's plane.
    back = np.clip((y - neck[1]) / 0.06 + 0.5, 0.0, 1.0)
    back = back * back * (3.0 - 2.0 * back)
    neckline = neck[2] - (straps.front_drop * (1.0 - back) + straps.back_drop * back)
    neck_hole = _quadrant_field(straps.inner * shoulder - side, z - neckline, straps.corner)
    armhole_z = shoulder_z - straps.armhole_drop
    armholes = _quadrant_field(side - straps.outer * shoulder, z - armhole_z, straps.corner)
    arms = np.maximum(0.1 * (0.5 - rig.group_weight(ARM_BONES, None)), z - armhole_z)
    return [neck[2] - z, neck_hole, armholes, arms]


def piece_fields(rig: BodyRig, spec: CutSpec, outfit_overlap: bool) -> tuple[np.ndarray, list]:
    """The hem field of a piece (>= 0 on the piece) and its free-hem fields (for the ease).

    Heights are relative to the pelvis (root head) and neck joints, so they follow the
    phenotype.
    """
    z = rig.verts[:, 2]
    pelvis = rig.joint("root")[2]
    free = []
    if spec.part == "top":
        neck = rig.joint("neck01")
        # A crew neck: a plane through the neck base, lower at the front (-Y) than the back.
        neckline = (neck[2] - 0.012 + 0.45 * (rig.verts[:, 1] - neck[1])) - z
        bottom = z - (pelvis + HEM_ABOVE_PELVIS)
        if spec.straps is not None:
            field = np.minimum.reduce([bottom] + strap_fields(rig, spec.straps))
            free = [bottom]
        else:
            sleeves = [_limb_field(rig, ARM_BONES, ["upperarm01", "lowerarm01", "wrist"],
                                   spec.sleeve_end, s) for s in "LR"]
            field = np.minimum.reduce([neckline, bottom] + sleeves)
            free = [bottom] + sleeves
    else:
        waist = waist_height(rig, outfit_overlap) - z
        legs = [_limb_field(rig, LEG_BONES, ["upperleg01", "lowerleg01", "foot"],
                            spec.leg_end, s) for s in "LR"]
        # Arms hang beside the hips in the A-pose; their skin is never part of a bottom.
        arms = 0.1 * (0.5 - rig.group_weight(ARM_BONES, None))
        field = np.minimum.reduce([waist, arms] + legs)
        free = legs
    return field, free


def inflate(verts: np.ndarray, faces: np.ndarray, normals: np.ndarray, ease: np.ndarray,
            body: MeshProximity, iterations: int = 12, clearance: float = 0.7) -> np.ndarray:
    """Offset a patch of the body surface outwards and relax it into a cloth-like shell.

    Laplacian smoothing bridges concave creases (armpits, crotch, between the buttocks)
    that a plain normal offset would fold into; after each round, points closer to the body
    than `clearance * ease` are pushed back out along the body's outward direction.
    Args:
        verts: (G, 3) points on the body.  normals: (G, 3) body normals there.
        ease: (G,) metres.  body: proximity index of the canonical body.
    Returns:
        (G, 3) float64 offset points.
    """
    op = meshops.smoothing_operator(faces, len(verts))
    shell = verts + ease[:, None] * normals
    minimum = clearance * ease
    for _ in range(iterations):
        shell = meshops.smooth(shell, op, 3, 0.5)
        shell = push_outside(shell, body, minimum)
    return shell


def wrinkles(verts: np.ndarray, normals: np.ndarray, amplitude: float,
             rng: np.random.Generator) -> np.ndarray:
    """Low-amplitude folds: a few sinusoids of the canonical position along the normal.

    Wave vectors lean towards Z, so folds run mostly around the torso and limbs, as gravity
    and bending make them.
    """
    offset = np.zeros(len(verts))
    for wavelength, weight in ((0.09, 1.0), (0.05, 0.5), (0.03, 0.25)):
        for _ in range(2):
            direction = rng.normal(size=3) * [0.5, 0.5, 1.0]
            direction /= np.linalg.norm(direction)
            k = 2.0 * np.pi / wavelength
            offset += weight * np.sin(k * verts @ direction + rng.uniform(0, 2 * np.pi))
    offset *= amplitude / 2.0
    return verts + offset[:, None] * normals


def build_piece(rig: BodyRig, body: MeshProximity, spec: CutSpec, outfit_overlap: bool,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One top or bottom: cut, inflate, wrinkle, keep outside. Returns verts, faces."""
    field, free = piece_fields(rig, spec, outfit_overlap)
    finite = np.where(np.isfinite(field), field, 1.0)
    hem = np.min([np.where(np.isfinite(f), f, 1e3) for f in free], axis=0)
    normals = vertex_normals(rig.verts, rig.faces)
    verts, faces, attrs = meshops.cut_by_field(rig.verts, rig.faces, finite,
                                               {"normal": normals, "hem": hem, "z": rig.verts[:, 2]})
    verts, faces, attrs = meshops.keep_largest_components(verts, faces, attrs)
    if len(faces) == 0:
        raise InputError(f"garment piece {spec.part} came out empty for this body")
    normal = attrs["normal"] / np.maximum(np.linalg.norm(attrs["normal"], axis=1, keepdims=True), 1e-12)
    loose = np.clip(1.0 - attrs["hem"] / spec.hem_falloff, 0.0, 1.0) ** 2
    ease = spec.ease + spec.hem_ease * loose
    if spec.part == "bottom":
        # A snug waistband over the top few centimetres (under the top's hem when layered).
        waist_z = waist_height(rig, outfit_overlap)
        band = np.clip((attrs["z"] - (waist_z - 0.05)) / 0.02, 0.0, 1.0)
        ease = ease * (1.0 - band) + WAISTBAND_EASE * band
    shell = inflate(verts, faces, normal, ease, body)
    shell_normals = vertex_normals(shell, faces)
    shell = wrinkles(shell, shell_normals, spec.wrinkle, rng)
    return push_outside(shell, body, 0.5 * ease), faces


def build_garment(rig: BodyRig, name: str, seed: int = 0) -> Garment:
    """The garment `name` (a key of registry.GARMENTS) for a canonical body.

    Args:
        rig: the canonical body.  name: garment option.  seed: wrinkle and flute seed.
    Returns:
        Garment in canonical space, its pieces in the registry's order.
    """
    if name not in GARMENTS:
        raise InputError(f"unknown garment {name!r}; choose one of {', '.join(GARMENTS)}")
    garment = GARMENTS[name]
    rng = np.random.default_rng(seed)
    body = MeshProximity(rig.verts, rig.outer_faces)
    layered = _has_top(garment)
    waist = waist_height(rig, layered)
    parts = [build_skirt(rig, body, piece.shape, rng, waist)
             if isinstance(piece.shape, SkirtSpec)
             else build_piece(rig, body, piece.shape, layered, rng) for piece in garment.pieces]
    verts, faces = concat_meshes(parts)
    pieces = np.concatenate([np.full(len(v), i, np.int64) for i, (v, _) in enumerate(parts)])
    return Garment(verts, faces, pieces, name)


def _has_top(garment: SynthGarment) -> bool:
    """Whether a bottom's (or a waist skirt's) waist must rise to tuck under the hem of a top
    of the same garment."""
    return any(isinstance(p.shape, CutSpec) and p.shape.part == "top" for p in garment.pieces)
