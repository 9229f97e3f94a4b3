"""Split a reconstructed outfit into its garment pieces, and say what each piece is.

The hmSDF reconstructs all clothing as one surface: a shirt over shorts comes out as one
connected mesh, joined where the hem meets the waistband. Geometry alone cannot tell that
seam from a dress's waist, so the cut is found where the appearance changes: for each
candidate height of a cut around the trunk (arms always go with the top, legs with the
bottom, by their skinning), the colours of a band just above it are compared with those of
a band just below it; a two-piece outfit shows a large change at its seam, a one-piece
garment none anywhere. The cut is straight (docs/architecture.md, "Garment pieces", says
what fitting it to the colour edge gave).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..geometry.mesh import face_areas, faces_to_numpy
from ..geometry.pinning import boundary_loops
from ..geometry.regions import connected_components
from .skeleton_layout import SkeletonLayout, skeleton_layout

TRUNK, UPPER, LOWER = 0, 1, 2
# Hellinger distance between the colour histograms of the bands above and below a cut that
# makes it a seam. Benchmark reconstructions (bench/pieces.py): one-piece dresses reach
# 0.14-0.22 anywhere, two-piece outfits 0.74-0.92 at their seam.
SEAM_DISTANCE = 0.55
BAND = 0.06          # metres: height of the compared bands
SEARCH_STEP = 0.01   # metres between candidate cut heights
MIN_PIECE_SHARE = 0.05  # of a part's area, for each side of a seam; of the outfit's, per part
# A hem this far from the leg bones hangs loose (a leg's radius plus some ease).
LOOSE_HEM = 0.10
_L_BINS, _AB_BINS = 4, 8  # lightness is binned coarser: shading changes it, dye does not


@dataclass
class OutfitPieces:
    """labels: (F,) int64 piece per face, 0 the largest.  kinds: a `core.garment_kinds`
    name per piece (None when the skeleton could not be read).  seam_distance: the largest
    colour change found at a cut (0 without colours)."""

    labels: np.ndarray
    kinds: list[str | None]
    seam_distance: float = 0.0

    @property
    def count(self) -> int:
        return len(self.kinds)


def limb_sides(layout: SkeletonLayout) -> np.ndarray:
    """(J,) TRUNK, UPPER (arms, from the clavicles) or LOWER (legs, from the hips) per bone
    of a `core.body.skeleton_layout.SkeletonLayout`; the head and face are trunk."""
    sides = np.full(len(layout.parents), TRUNK, np.int64)
    limbs = [(LOWER, leg.hip or leg.upper) for leg in layout.legs.values()] + \
        [(UPPER, arm.clavicle or arm.upper) for arm in layout.arms.values()]
    for side, chain in limbs:
        sides[[chain[0], *layout.descendants(chain[0])]] = side
    return sides


@dataclass(frozen=True)
class _Figure:
    """What the skeleton says about where garments sit: the layout, the limb side per bone,
    and the heights of the hips, the chest (where the arms leave) and the feet."""

    layout: SkeletonLayout
    sides: np.ndarray
    hips: float
    chest: float
    feet: float


def _figure(layout: SkeletonLayout, rest_joints) -> _Figure:
    height = np.asarray(rest_joints, np.float64)[:, 2]
    sides = limb_sides(layout)
    return _Figure(layout, sides, float(height[layout.hips]), float(height[layout.spine[-1]]),
                   float(height[sides == LOWER].min()))


def face_colours(loop_uvs: np.ndarray, image: np.ndarray) -> np.ndarray:
    """(F, 4, 3) float64 CIE Lab samples (OpenCV's 8-bit scale) of an RGB texture at each
    face's corners and centre, from its (F*3, 2) loop UVs."""
    import cv2

    size_y, size_x = image.shape[:2]
    uv = np.asarray(loop_uvs, np.float64).reshape(-1, 3, 2)
    points = np.concatenate([uv, uv.mean(axis=1, keepdims=True)], axis=1)
    col = np.clip((points[..., 0] * size_x).astype(np.int64), 0, size_x - 1)
    row = np.clip(((1 - points[..., 1]) * size_y).astype(np.int64), 0, size_y - 1)
    lab = cv2.cvtColor(np.ascontiguousarray(image[..., :3], np.uint8), cv2.COLOR_RGB2LAB)
    return lab[row, col].astype(np.float64)


def _bins(samples: np.ndarray) -> np.ndarray:
    light = np.clip(samples[..., 0] * _L_BINS / 256, 0, _L_BINS - 1).astype(np.int64)
    a = np.clip(samples[..., 1] * _AB_BINS / 256, 0, _AB_BINS - 1).astype(np.int64)
    b = np.clip(samples[..., 2] * _AB_BINS / 256, 0, _AB_BINS - 1).astype(np.int64)
    return (light * _AB_BINS + a) * _AB_BINS + b


def _histogram(bins: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Normalised histogram of (N, S) bin ids, each row weighted by `weights` (N,)."""
    total = np.bincount(bins.ravel(), np.repeat(weights, bins.shape[1]),
                        minlength=_L_BINS * _AB_BINS * _AB_BINS)
    return total / max(total.sum(), 1e-12)


def _hellinger(p: np.ndarray, q: np.ndarray) -> float:
    return float(np.sqrt(max(0.0, 1.0 - np.sqrt(p * q).sum())))


def _straight_cut(corner_height, corner_limb, cut: float) -> np.ndarray:
    """(F,) bool: faces below a cut at `cut`, from their corners' (F, 3) heights and the
    limb sides their vertices are skinned to (legs always below, arms above)."""
    below = (corner_limb == LOWER) | ((corner_limb == TRUNK) & (corner_height < cut))
    return below.sum(axis=1) >= 2


def _vertex_limbs(weights, sides) -> np.ndarray:
    """(V,) the limb side each vertex is mostly skinned to."""
    weights = np.asarray(weights, np.float64)
    return np.argmax(np.stack([weights[:, sides == s].sum(axis=1)
                               for s in (TRUNK, UPPER, LOWER)], axis=1), axis=1)


def find_seam(corner_height, corner_limb, area, figure: _Figure, colours
              ) -> tuple[float, float]:
    """The cut height with the largest colour change across it, and that change (the
    Hellinger distance of the two bands' colour histograms), for faces with (F, 3) corner
    heights and limb sides, (F,) areas and (F, S, 3) `face_colours`.

    Hems and waistbands lie between just under the hips and the middle of the trunk;
    above, a strap or neckline would compare cloth with skin.
    """
    face_height = corner_height.mean(axis=1)
    bins = _bins(colours)
    best = (0.0, 0.0)
    minimum = 0.01 * area.sum()
    for cut in np.arange(figure.hips - BAND, 0.5 * (figure.hips + figure.chest), SEARCH_STEP):
        below = _straight_cut(corner_height, corner_limb, cut)
        above_band = ~below & (face_height >= cut) & (face_height < cut + BAND)
        below_band = below & (face_height < cut) & (face_height >= cut - BAND)
        if area[above_band].sum() < minimum or area[below_band].sum() < minimum:
            continue
        distance = _hellinger(_histogram(bins[above_band], area[above_band]),
                              _histogram(bins[below_band], area[below_band]))
        if distance > best[1]:
            best = (float(cut), distance)
    return best


def _clean_sides(faces, below: np.ndarray, area: np.ndarray) -> np.ndarray:
    """Each side kept as its largest connected parts: small islands join the side around."""
    out = below.copy()
    for side in (True, False):
        count, comp = connected_components(faces, out == side)
        if count <= 1:
            continue
        sizes = np.bincount(comp[comp >= 0], weights=area[comp >= 0], minlength=count)
        small = np.flatnonzero(sizes < 0.1 * sizes.max())
        out[np.isin(comp, small)] = not side
    return out


def _leg_axis_distance(points, parents, rest_joints, sides) -> np.ndarray:
    """(N,) distance of each point from the nearest leg bone (joint to joint)."""
    parents = np.asarray(parents, np.int64)
    joints = np.asarray(rest_joints, np.float64)
    bones = [j for j in range(len(parents))
             if sides[j] == LOWER and parents[j] >= 0 and sides[parents[j]] == LOWER]
    start, end = joints[parents[bones]], joints[bones]
    along = end - start
    t = np.clip(((points[:, None] - start) * along).sum(-1)
                / np.maximum((along * along).sum(-1), 1e-12), 0, 1)
    return np.linalg.norm(points[:, None] - (start + t[..., None] * along), axis=-1).min(1)


def guess_kind(verts, faces, limb: np.ndarray, figure: _Figure, rest_joints) -> str:
    """A `core.garment_kinds` name for one piece, from what it covers and how it opens.

    Mostly over the trunk and arms: a shirt. Over the legs and above the middle of the
    trunk (waistbands sit 5-15 cm above the hip joints): a dress. Over the legs from the
    waist: a skirt when it opens below the hips in one loop or its longest opening there is
    loose (more than LOOSE_HEM from the leg bones), else shorts when it ends above the knees,
    trousers when below.
    """
    height = verts[:, 2]
    used = np.unique(faces)
    area = face_areas(verts, faces)
    on_legs = area[(limb[faces] == LOWER).sum(axis=1) >= 2].sum() / max(area.sum(), 1e-12)
    if on_legs < 0.2:
        return "shirt"
    if height[used].max() > 0.5 * (figure.hips + figure.chest):
        return "dress"
    loops, lengths = boundary_loops(verts, faces)
    on_loop = loops >= 0
    mean_height = np.bincount(loops[on_loop], weights=height[on_loop], minlength=len(lengths)) \
        / np.maximum(np.bincount(loops[on_loop], minlength=len(lengths)), 1)
    openings = np.flatnonzero((lengths > 0.1) & (mean_height < figure.hips - 0.05))
    if len(openings) == 1:
        return "skirt"
    hem = np.isin(loops, openings)
    distance = _leg_axis_distance(verts[hem], figure.layout.parents, rest_joints, figure.sides)
    per_opening = np.bincount(np.searchsorted(openings, loops[hem]), weights=distance,
                              minlength=len(openings)) \
        / np.maximum(np.bincount(np.searchsorted(openings, loops[hem]),
                                 minlength=len(openings)), 1)
    # The hem is the longest opening: a reconstructed skirt may also keep short tunnels
    # round the legs under it (docs/reconstruction.md, "Holes in loose clothing").
    if len(openings) and per_opening[np.argmax(lengths[openings])] > LOOSE_HEM:
        return "skirt"
    return "shorts" if height[used].min() > 0.5 * (figure.hips + figure.feet) else "trousers"


def split_outfit(verts, faces, weights, bone_names, parents, rest_joints, colours=None
                 ) -> OutfitPieces:
    """The garment pieces of a reconstructed outfit (canonical space, Z up).

    Args:
        verts (V, 3), faces (F, 3): the clothing mesh; weights (V, J): its skinning;
        bone_names (J,), parents (J,), rest_joints (J, 3): the skeleton.
        colours: `face_colours` of its texture, or None (pieces are then only the
            connected parts of the mesh).
    Pieces are the mesh's connected parts, each cut once more at its seam when the colour
    change there reaches SEAM_DISTANCE and both sides hold MIN_PIECE_SHARE of its area.
    A skeleton without two arms and two legs off a trunk gives the connected parts with no
    kind (None).
    """
    verts = np.asarray(verts, np.float64)
    faces = faces_to_numpy(faces)
    count, labels = connected_components(faces)
    area = face_areas(verts, faces)
    try:
        layout = skeleton_layout(list(bone_names), parents, rest_joints)
    except InputError:
        layout = None
    seam_distance = 0.0
    figure = None if layout is None else _figure(layout, rest_joints)
    if figure is not None:
        limb = _vertex_limbs(weights, figure.sides)
        part_area = np.bincount(labels, weights=area, minlength=count)
        # Parts too small to hold two garments (specks, a cuff) are left whole.
        for c in np.flatnonzero(part_area >= MIN_PIECE_SHARE * area.sum()) \
                if colours is not None else ():
            piece = np.flatnonzero(labels == c)
            sub = faces[piece]
            corner_height, corner_limb = verts[sub, 2], limb[sub]
            cut, distance = find_seam(corner_height, corner_limb, area[piece], figure,
                                      colours[piece])
            seam_distance = max(seam_distance, distance)
            if distance < SEAM_DISTANCE:
                continue
            below = _clean_sides(sub, _straight_cut(corner_height, corner_limb, cut),
                                 area[piece])
            share = area[piece][below].sum() / area[piece].sum()
            if min(share, 1 - share) >= MIN_PIECE_SHARE:
                labels[piece[below]] = labels.max() + 1
    # Renumber: largest area first.
    ids, labels = np.unique(labels, return_inverse=True)
    order = np.argsort(-np.bincount(labels, weights=area))
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    labels = rank[labels].astype(np.int64)
    kinds = [None if figure is None else
             guess_kind(verts, faces[labels == k], limb, figure, rest_joints)
             for k in range(len(ids))]
    return OutfitPieces(labels, kinds, seam_distance)
