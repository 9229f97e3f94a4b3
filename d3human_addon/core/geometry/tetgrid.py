"""Tetrahedral grids: a Kuhn (Freudenthal) subdivision of a cubic lattice, cut to a narrow band.

Every cube of the lattice is split into the 6 tetrahedra that walk from its minimum corner to
its maximum corner, one axis at a time. All cubes use the same split, so every face diagonal
runs from the face's minimum corner to its maximum corner in both cubes that share it: the
tetrahedra of neighbouring cubes meet face to face (a conforming mesh).

The edge list is unique and computed once per grid, because recomputing it with
`torch.unique` on every optimizer step was measured to cost over half a step.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..errors import InputError
from ..io.atomic import save_npz

# Local corner pairs of the 6 edges of a tetrahedron; `TetGrid.tet_edges` follows this order.
TET_EDGE_PAIRS = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]], dtype=np.int64)

DEFAULT_CACHE_DIR = Path("~/.cache/d3human/tetgrids")

# Bumped whenever the layout of a cached grid changes, so old cache files are never reused.
_CACHE_VERSION = 1
# Lattice points per sdf call: bounds the memory an sdf implementation may need per call.
_SDF_CHUNK = 1 << 18


def _kuhn_cube_tets() -> np.ndarray:
    """(6, 4) int64 corner bits (x + 2y + 4z) of the Kuhn tetrahedra of a unit cube.

    Each tetrahedron follows one permutation of the axes; odd permutations would have
    negative volume, so their last two corners are swapped to make all 6 positive.
    """
    tets = []
    for perm in itertools.permutations(range(3)):
        corner, path = 0, [0]
        for axis in perm:
            corner |= 1 << axis
            path.append(corner)
        inversions = sum(perm[i] > perm[j] for i in range(3) for j in range(i + 1, 3))
        if inversions % 2:
            path[2], path[3] = path[3], path[2]
        tets.append(path)
    return np.array(tets, dtype=np.int64)


KUHN_CUBE_TETS = _kuhn_cube_tets()


@dataclass(frozen=True, eq=False)
class TetGrid:
    """A tetrahedral mesh with its unique edges.

    Attributes:
        verts: (Vt, 3) float32, metres, canonical space; the undeformed grid positions.
        tets: (T, 4) int64 indices into `verts`; positively oriented for built grids.
        edges: (E, 2) int64 indices into `verts`, each row sorted (edges[:, 0] < edges[:, 1]),
            every edge of every tetrahedron exactly once.
        tet_edges: (T, 6) int64 indices into `edges`, local order `TET_EDGE_PAIRS`.
        cell: lattice spacing in metres (edge length of a cube).
        sdf: optional (Vt,) float32 metres, the signed distance the grid was built from,
            sampled at `verts` (negative inside); a natural initial value of a per-vertex SDF.
    All tensors live on the same device (CPU as built; see `to`).
    """

    verts: torch.Tensor
    tets: torch.Tensor
    edges: torch.Tensor
    tet_edges: torch.Tensor
    cell: float
    sdf: torch.Tensor | None = None

    @staticmethod
    def from_tets(verts, tets, cell: float, sdf=None) -> "TetGrid":
        """Build a grid from any tetrahedral mesh, computing the unique edges.

        Args:
            verts: (Vt, 3) array-like, metres.
            tets: (T, 4) array-like of integer indices into `verts`.
            cell: typical edge length in metres (stored, used by callers for step sizes).
            sdf: optional (Vt,) array-like, metres.
        Returns:
            TetGrid on the CPU.
        """
        verts = np.asarray(verts, dtype=np.float32)
        tets = np.asarray(tets, dtype=np.int64)
        if verts.ndim != 2 or verts.shape[1] != 3:
            raise InputError(f"tet grid verts must have shape (Vt, 3), got {verts.shape}")
        if tets.ndim != 2 or tets.shape[1] != 4:
            raise InputError(f"tet grid tets must have shape (T, 4), got {tets.shape}")
        if tets.size and (tets.min() < 0 or tets.max() >= len(verts)):
            raise InputError(f"tet grid tets index outside verts [0, {len(verts)})")
        if not cell > 0:
            raise InputError(f"tet grid cell must be positive, got {cell}")
        edges, tet_edges = unique_tet_edges(tets, len(verts))
        sdf_t = None if sdf is None else torch.from_numpy(np.asarray(sdf, dtype=np.float32))
        return TetGrid(torch.from_numpy(verts), torch.from_numpy(tets), torch.from_numpy(edges),
                       torch.from_numpy(tet_edges), float(cell), sdf_t)

    @property
    def num_verts(self) -> int:
        return int(self.verts.shape[0])

    @property
    def num_tets(self) -> int:
        return int(self.tets.shape[0])

    @property
    def num_edges(self) -> int:
        return int(self.edges.shape[0])

    def to(self, device) -> "TetGrid":
        """The same grid with every tensor on `device` (a torch.device or string)."""
        return TetGrid(self.verts.to(device), self.tets.to(device), self.edges.to(device),
                       self.tet_edges.to(device), self.cell,
                       None if self.sdf is None else self.sdf.to(device))


def unique_tet_edges(tets: np.ndarray, num_verts: int) -> tuple[np.ndarray, np.ndarray]:
    """The unique edges of a tetrahedral mesh and each tetrahedron's 6 edge indices.

    Args:
        tets: (T, 4) int64 vertex indices.
        num_verts: number of vertices Vt (for the pair encoding).
    Returns:
        edges: (E, 2) int64, rows sorted, ordered by (edges[:, 0], edges[:, 1]).
        tet_edges: (T, 6) int64 indices into `edges`, local order `TET_EDGE_PAIRS`.
    """
    pairs = tets[:, TET_EDGE_PAIRS]                        # (T, 6, 2)
    lo = pairs.min(axis=2)
    hi = pairs.max(axis=2)
    keys = lo * np.int64(num_verts) + hi
    uniq, inverse = np.unique(keys.reshape(-1), return_inverse=True)
    edges = np.stack([uniq // num_verts, uniq % num_verts], axis=1)
    return edges.astype(np.int64), inverse.reshape(-1, 6).astype(np.int64)


def _lattice_shape(bbox_min: np.ndarray, bbox_max: np.ndarray, cell: float) -> np.ndarray:
    """(3,) int64 lattice points per axis (x, y, z) covering the box with spacing `cell`."""
    return np.ceil((bbox_max - bbox_min) / cell - 1e-6).astype(np.int64) + 1


def _lattice_points(bbox_min: np.ndarray, cell: float, shape: np.ndarray,
                    flat: np.ndarray) -> np.ndarray:
    """(N, 3) float32 metres: positions of flat lattice indices i + nx * (j + ny * k)."""
    nx, ny = shape[0], shape[1]
    ijk = np.stack([flat % nx, (flat // nx) % ny, flat // (nx * ny)], axis=1)
    return (bbox_min + ijk * cell).astype(np.float32)


def sample_sdf_on_lattice(sdf_fn: Callable, bbox_min: np.ndarray, cell: float,
                          shape: np.ndarray, torch_points: bool = False) -> np.ndarray:
    """Evaluate `sdf_fn` on every lattice point, in chunks.

    Returns:
        (nz, ny, nx) float32 signed distances, metres.
    """
    total = int(np.prod(shape))
    out = np.empty(total, dtype=np.float32)
    for start in range(0, total, _SDF_CHUNK):
        stop = min(start + _SDF_CHUNK, total)
        points = _lattice_points(bbox_min, cell, shape, np.arange(start, stop, dtype=np.int64))
        value = sdf_fn(torch.from_numpy(points) if torch_points else points)
        if isinstance(value, torch.Tensor):
            value = value.detach().cpu().numpy()
        value = np.asarray(value, dtype=np.float32).reshape(-1)
        if value.shape[0] != stop - start:
            raise InputError(f"sdf_fn returned {value.shape[0]} values for {stop - start} points")
        out[start:stop] = value
    if not np.isfinite(out).all():
        raise InputError("sdf_fn returned NaN or infinite values on the tet grid lattice")
    return out.reshape(shape[2], shape[1], shape[0])


def _any_corner(mask: np.ndarray) -> np.ndarray:
    """(nz-1, ny-1, nx-1) bool: any of a cube's 8 corners is set in the (nz, ny, nx) mask."""
    out = np.zeros(tuple(s - 1 for s in mask.shape), dtype=bool)
    for dz, dy, dx in itertools.product((0, 1), repeat=3):
        out |= mask[dz:dz + out.shape[0], dy:dy + out.shape[1], dx:dx + out.shape[2]]
    return out


def band_tets(sdf_lattice: np.ndarray, margin: float,
              extra: np.ndarray | None = None) -> np.ndarray:
    """Kuhn tetrahedra of the band: any corner within `margin` of the surface, or crossing it.

    Args:
        sdf_lattice: (nz, ny, nx) float32 signed distance at lattice points, metres.
        margin: band half-width in metres.
        extra: (nz, ny, nx) bool lattice points that belong to the band too, or None.
    Returns:
        (T, 4) int64 flat lattice indices i + nx * (j + ny * k).
    """
    nz, ny, nx = sdf_lattice.shape
    near = np.abs(sdf_lattice) <= margin
    if extra is not None:
        near |= extra
    inside = sdf_lattice < 0
    # Cubes first, so the 6x larger per-tet arrays only exist for candidate cubes.
    keep_cube = _any_corner(near) | (_any_corner(inside) & _any_corner(~inside))
    k, j, i = np.nonzero(keep_cube)
    base = i + nx * (j + ny * k)
    bits = np.arange(8)
    corner_offset = (bits & 1) + nx * ((bits >> 1) & 1) + nx * ny * ((bits >> 2) & 1)
    tets = (base[:, None, None] + corner_offset[KUHN_CUBE_TETS][None]).reshape(-1, 4)
    near_flat, inside_flat = near.reshape(-1), inside.reshape(-1)
    n_inside = inside_flat[tets].sum(axis=1)
    keep = near_flat[tets].any(axis=1) | ((n_inside > 0) & (n_inside < 4))
    return tets[keep]


def build_band_grid(sdf_fn: Callable, bbox_min, bbox_max, cell: float, margin: float, *,
                    cache_dir: str | os.PathLike | None = None, cache_key: str | None = None,
                    use_cache: bool = True, torch_points: bool = False,
                    grow: Callable | None = None) -> TetGrid:
    """A Kuhn tetrahedral grid confined to a narrow band around the zero level of `sdf_fn`.

    Keeps every tetrahedron with a corner within `margin` of the surface (|sdf| <= margin) or
    whose corners straddle it, or a corner that `grow` adds; unused lattice points are dropped
    and the rest renumbered.

    Args:
        sdf_fn: callable, points (N, 3) float32 metres (numpy, or torch CPU when
            `torch_points`) -> (N,) signed distance in metres, negative inside (numpy or
            torch). Called on chunks of at most 2**18 points.
        bbox_min, bbox_max: (3,) metres, the box to fill; the lattice starts at bbox_min and
            is extended by up to one cell so that it covers bbox_max.
        cell: lattice spacing in metres.
        margin: band half-width in metres (for example 3 cells).
        cache_dir: folder of cached grids (.npz); None means `~/.cache/d3human/tetgrids`.
        cache_key: a string naming the sdf (for example a hash of the body shape). With it,
            a cached grid is found without evaluating `sdf_fn`; without it, the key is a
            hash of the sdf samples on the lattice.
        use_cache: False neither reads nor writes the cache.
        torch_points: pass torch tensors to `sdf_fn` instead of numpy arrays.
        grow: None, or a callable (P, 3) float32 points, (P,) float32 sdf -> (P,) bool,
            called once on the lattice points outside the band (sdf > margin): those it
            keeps belong to the band too. Its answer is part of the cache key, so a grown
            grid is found in the cache only after the sdf is sampled.
    Returns:
        TetGrid on the CPU, with `sdf` set to the sampled signed distance.
    Raises:
        InputError: bad box, cell or margin, an sdf_fn returning the wrong shape or NaN, or a
            band that contains no tetrahedra.
    """
    bbox_min = np.asarray(bbox_min, dtype=np.float64).reshape(-1)
    bbox_max = np.asarray(bbox_max, dtype=np.float64).reshape(-1)
    if bbox_min.shape != (3,) or bbox_max.shape != (3,) or not (bbox_max > bbox_min).all():
        raise InputError(f"tet grid bbox must be two (3,) points with max > min, "
                         f"got {bbox_min} and {bbox_max}")
    if not (cell > 0 and margin > 0):
        raise InputError(f"tet grid cell and margin must be positive, got {cell} and {margin}")
    shape = _lattice_shape(bbox_min, bbox_max, cell)
    if int(np.prod(shape)) > 2 ** 31:
        raise InputError(f"tet grid lattice {shape.tolist()} is too large; use a larger cell")
    params = {"v": _CACHE_VERSION, "cell": float(cell), "margin": float(margin),
              "bbox_min": bbox_min.tolist(), "bbox_max": bbox_max.tolist()}
    folder = Path(cache_dir if cache_dir is not None else DEFAULT_CACHE_DIR).expanduser()
    path = None
    key = None if cache_key is None else cache_key.encode("utf-8")
    if use_cache and key is not None and grow is None:
        path = folder / f"{_digest(params, key)}.npz"
        grid = _load_cached(path)
        if grid is not None:
            return grid
    sdf_lattice = sample_sdf_on_lattice(sdf_fn, bbox_min, cell, shape, torch_points)
    extra = None if grow is None else _grown(grow, sdf_lattice, bbox_min, cell, shape, margin)
    if use_cache and path is None:
        payload = (sdf_lattice.tobytes() if key is None else key) + \
            (b"" if extra is None else b"grown" + np.packbits(extra).tobytes())
        path = folder / f"{_digest(params, payload)}.npz"
        grid = _load_cached(path)
        if grid is not None:
            return grid
    grid = _grid_from_lattice(sdf_lattice, bbox_min, cell, shape, margin, extra)
    if path is not None:
        save_npz(path, verts=grid.verts.numpy(), tets=grid.tets.numpy(),
                 edges=grid.edges.numpy(), tet_edges=grid.tet_edges.numpy(),
                 sdf=grid.sdf.numpy(), cell=np.float64(grid.cell))
    return grid


def _grown(grow: Callable, sdf_lattice: np.ndarray, bbox_min: np.ndarray, cell: float,
           shape: np.ndarray, margin: float) -> np.ndarray:
    """(nz, ny, nx) bool: the lattice points beyond the band that `grow` keeps."""
    flat = sdf_lattice.reshape(-1)
    candidates = np.flatnonzero(flat > margin)
    keep = np.asarray(grow(_lattice_points(bbox_min, cell, shape, candidates),
                           flat[candidates]), dtype=bool).reshape(-1)
    if keep.shape[0] != len(candidates):
        raise InputError(f"grow returned {keep.shape[0]} values for {len(candidates)} points")
    extra = np.zeros(flat.shape[0], dtype=bool)
    extra[candidates[keep]] = True
    return extra.reshape(sdf_lattice.shape)


def _grid_from_lattice(sdf_lattice: np.ndarray, bbox_min: np.ndarray, cell: float,
                       shape: np.ndarray, margin: float,
                       extra: np.ndarray | None = None) -> TetGrid:
    lattice_tets = band_tets(sdf_lattice, margin, extra)
    if len(lattice_tets) == 0:
        raise InputError(f"no tetrahedra within {margin} m of the sdf zero level inside the "
                         f"box {bbox_min.tolist()} + {(shape - 1) * cell}; check the sdf sign "
                         f"and the box")
    used = np.zeros(sdf_lattice.size, dtype=bool)
    used[lattice_tets.reshape(-1)] = True
    remap = np.cumsum(used, dtype=np.int64) - 1
    kept = np.nonzero(used)[0]
    verts = _lattice_points(bbox_min, cell, shape, kept)
    return TetGrid.from_tets(verts, remap[lattice_tets], cell,
                             sdf=sdf_lattice.reshape(-1)[kept])


def _digest(params: dict, payload: bytes) -> str:
    h = hashlib.sha256(json.dumps(params, sort_keys=True).encode("utf-8"))
    h.update(payload)
    return h.hexdigest()[:32]


def _load_cached(path: Path) -> TetGrid | None:
    """The grid stored at `path`, or None when it is missing or unreadable (then rebuilt)."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in
                      ("verts", "tets", "edges", "tet_edges", "sdf", "cell")}
    except (OSError, ValueError, KeyError):
        return None
    n = len(arrays["verts"])
    if (arrays["tets"].ndim != 2 or arrays["tet_edges"].shape != (len(arrays["tets"]), 6)
            or arrays["sdf"].shape != (n,)):
        return None
    return TetGrid(torch.from_numpy(arrays["verts"].astype(np.float32)),
                   torch.from_numpy(arrays["tets"].astype(np.int64)),
                   torch.from_numpy(arrays["edges"].astype(np.int64)),
                   torch.from_numpy(arrays["tet_edges"].astype(np.int64)),
                   float(arrays["cell"]), torch.from_numpy(arrays["sdf"].astype(np.float32)))
