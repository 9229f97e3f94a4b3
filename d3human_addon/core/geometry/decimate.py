"""Fewer triangles for game use: quadric edge collapse (fast-simplification) of a result's
body and garment, with the skinning weights and per-frame detail carried over.

    lighter = decimate_result(result, triangles=5000)   # body <= 5000, each garment part too

Each new vertex takes its weights and detail offsets from the closest point of the original
surface: the barycentric blend of that triangle's corners (weights renormalised to sum to 1).
Build Scene decimates before baking, so the texture is baked onto the decimated mesh.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import InputError


@dataclasses.dataclass(frozen=True)
class Decimated:
    """verts (V', 3) float64 (unit of the input), faces (F', 3) int64; source_face (V',)
    int64 the original triangle holding each new vertex's closest point, source_bary
    (V', 3) float64 its barycentrics there."""

    verts: np.ndarray
    faces: np.ndarray
    source_face: np.ndarray
    source_bary: np.ndarray

    def carry(self, values: np.ndarray, faces: np.ndarray, axis: int = 0) -> np.ndarray:
        """Per-vertex `values` of the original mesh (`faces` its triangles; vertices along
        `axis`) at the new vertices: the barycentric blend at each closest point."""
        values = np.moveaxis(np.asarray(values, np.float64), axis, 0)
        corners = faces[self.source_face]                           # (V', 3)
        blended = np.einsum("vk,vk...->v...", self.source_bary, values[corners])
        return np.moveaxis(blended, 0, axis)


def decimate_mesh(verts: np.ndarray, faces: np.ndarray, triangles: int) -> Decimated:
    """`verts` (V, 3), `faces` (F, 3) reduced to about `triangles` triangles by quadric edge
    collapse (a mesh already at or under it comes back as it is, with its own vertices as
    the sources).

    Raises:
        InputError: `triangles` is under 4.
    """
    from .proximity import TriangleProximity

    verts = np.asarray(verts, np.float64)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    if triangles < 4:
        raise InputError(f"triangles {triangles}: a mesh needs at least 4 triangles")
    if len(faces) <= triangles:
        new_verts, new_faces = verts, faces
    else:
        import fast_simplification

        new_verts, new_faces = fast_simplification.simplify(
            verts, faces.astype(np.int32), target_count=int(triangles))
        new_verts, new_faces = _without_duplicate_faces(
            np.asarray(new_verts, np.float64), np.asarray(new_faces, np.int64).reshape(-1, 3))
    closest = TriangleProximity(verts, faces).query(new_verts)
    return Decimated(new_verts, new_faces, closest.face, closest.bary)


def _without_duplicate_faces(verts, faces):
    """Edge collapse can fold two triangles onto the same three vertices (Blender drops
    such duplicates, and the UVs would no longer match the loops): a back-to-back pair goes
    (its edges stay with the surface around it), of identical ones the first stays; the
    vertices no face uses go too."""
    order = np.argmin(faces, axis=1)[:, None]
    rolled = np.take_along_axis(faces, (order + np.arange(3)) % 3, axis=1)  # min first
    _, group, counts = np.unique(np.sort(faces, axis=1), axis=0, return_inverse=True,
                                 return_counts=True)
    group = group.ravel()
    keep = counts[group] == 1
    for g in np.flatnonzero(counts > 1):
        members = np.flatnonzero(group == g)
        if len(np.unique(rolled[members], axis=0)) == 1:
            keep[members[0]] = True
    used, faces = np.unique(faces[keep], return_inverse=True)
    return verts[used], faces.reshape(-1, 3)


def decimate_result(result, triangles: int):
    """A copy of `result` (a `core.io.result.ResultFolder`) with its body reduced to
    `triangles` triangles and each connected part of its garment mesh to as many (a part
    with fewer keeps its own); skinning weights renormalised, detail offsets carried along.
    `triangles` 0 returns `result` itself.

    Raises:
        InputError: `triangles` is negative or under 4.
    """
    check_triangles(triangles)
    if triangles == 0:
        return result
    body = decimate_mesh(result.body_verts, result.body_faces, triangles)
    cloth_verts, cloth_faces, cloth_weights, cloth_detail = _decimate_parts(
        result.cloth_verts, result.cloth_faces, result.cloth_weights, result.cloth_detail,
        triangles)
    return dataclasses.replace(
        result, body_verts=body.verts.astype(np.float32), body_faces=body.faces,
        body_weights=_weights(body.carry(result.body_weights, result.body_faces)),
        body_detail=None if result.body_detail is None else
        body.carry(result.body_detail, result.body_faces, axis=1).astype(np.float32),
        cloth_verts=cloth_verts, cloth_faces=cloth_faces, cloth_weights=cloth_weights,
        cloth_detail=cloth_detail)


def check_triangles(triangles: int) -> None:
    """Raises InputError unless `triangles` is 0 (keep the meshes) or at least 4."""
    if triangles != 0 and triangles < 4:
        raise InputError(f"triangles {triangles}: give 0 (keep the meshes) or a count of at "
                         "least 4 triangles per mesh")


def _decimate_parts(verts, faces, weights, detail, triangles):
    """`decimate_mesh` of each connected part; the parts' arrays joined again."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = np.asarray(faces, np.int64)
    rows = np.repeat(np.arange(len(faces)), 3)
    incidence = coo_matrix((np.ones(3 * len(faces)), (rows, faces.ravel())),
                           shape=(len(faces), len(verts))).tocsr()
    _, part = connected_components(incidence @ incidence.T, directed=False)
    out_verts, out_faces, out_weights, out_detail = [], [], [], []
    offset = 0
    for k in range(part.max() + 1 if len(part) else 0):
        used, local = np.unique(faces[part == k], return_inverse=True)
        local = local.reshape(-1, 3)
        piece = decimate_mesh(verts[used], local, triangles)
        out_verts.append(piece.verts)
        out_faces.append(piece.faces + offset)
        out_weights.append(_weights(piece.carry(weights[used], local)))
        if detail is not None:
            out_detail.append(piece.carry(detail[:, used], local, axis=1))
        offset += len(piece.verts)
    return (np.concatenate(out_verts).astype(np.float32), np.concatenate(out_faces),
            np.concatenate(out_weights),
            None if detail is None else np.concatenate(out_detail, axis=1).astype(np.float32))


def _weights(blended: np.ndarray) -> np.ndarray:
    """(V, J) float32 rows clipped at 0 and summing to 1."""
    blended = np.clip(blended, 0, None)
    return (blended / blended.sum(axis=1, keepdims=True).clip(1e-12)).astype(np.float32)
