"""Signed distance to a closed triangle mesh (negative inside): the body SDF that initialises
the tet grid, clearance checks of clothing against bodies, body completion.

Distance: exact, from `TriangleProximity` (BVH + Voronoi regions of the nearest triangle).
Sign: the angle-weighted pseudo-normal of the nearest feature (face, edge or vertex;
Baerentzen & Aanaes 2005), which is exact for a closed, consistently oriented manifold and
costs nothing beyond the distance query. The mesh must be closed: `MeshSDF` refuses one with
boundary or non-manifold edges. anny's skin (`BodyModel.shell_faces()`) is closed; its
eyeballs and teeth are separate closed components inside or through it, so pass the shell
only: with them the nearest feature could be an eyeball seen from inside the head.
"""

from __future__ import annotations

import numpy as np
import torch

from ..errors import InputError
from .closest_point import EDGE_AB, EDGE_AC, EDGE_BC, VERT_A, VERT_B, VERT_C
from .proximity import TriangleProximity, face_normals


class MeshSDF:
    """Callable signed distance of a closed triangle mesh.

    Args:
        verts: (V, 3) float, metres (tensor or array).
        faces: (F, 3) int, consistently oriented outward (counter-clockwise seen from outside).
    Call:
        points (N, 3) tensor or array -> (N,) signed distance, metres, negative inside
        (float32 tensor on the points' device for tensor input, float64 array otherwise).
    """

    def __init__(self, verts, faces):
        v = (verts.detach().cpu().numpy() if isinstance(verts, torch.Tensor) else np.asarray(verts))
        f = (faces.detach().cpu().numpy() if isinstance(faces, torch.Tensor) else np.asarray(faces))
        v, f = v.astype(np.float64), f.astype(np.int64)
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise InputError(f"MeshSDF: faces must be (F, 3) with F >= 1, got {f.shape}")
        edges = np.sort(np.stack([f[:, [0, 1]], f[:, [0, 2]], f[:, [1, 2]]], 1), axis=2)
        unique, edge_id, counts = np.unique(edges.reshape(-1, 2), axis=0, return_inverse=True,
                                            return_counts=True)
        if np.any(counts != 2):
            raise InputError(f"MeshSDF: the mesh is not closed ({int(np.sum(counts == 1))} "
                             f"boundary and {int(np.sum(counts > 2))} non-manifold edges); "
                             "a signed distance needs a watertight surface")
        self.proximity = TriangleProximity(v, f)
        tri = v[f]
        face_n, _ = face_normals(v, f)
        self.face_normals = face_n
        # Edge pseudo-normals: sum of the two adjacent face normals.
        self.edge_of_face = edge_id.reshape(-1, 3)  # columns: edges ab, ac, bc
        self.edge_normals = np.zeros((len(unique), 3))
        np.add.at(self.edge_normals, self.edge_of_face.reshape(-1), np.repeat(face_n, 3, axis=0))
        # Vertex pseudo-normals: face normals weighted by the incident angle.
        self.vertex_normals = np.zeros((len(v), 3))
        for corner in range(3):
            e1 = tri[:, (corner + 1) % 3] - tri[:, corner]
            e2 = tri[:, (corner + 2) % 3] - tri[:, corner]
            cos = np.einsum("ij,ij->i", e1, e2) / np.clip(
                np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-300, None)
            angle = np.arccos(np.clip(cos, -1.0, 1.0))
            np.add.at(self.vertex_normals, f[:, corner], angle[:, None] * face_n)
        self.faces = f

    def pseudo_normals(self, face: np.ndarray, feature: np.ndarray) -> np.ndarray:
        """(N, 3) pseudo-normal of the closest feature (not normalized)."""
        f = self.faces[face]
        e = self.edge_of_face[face]
        out = self.face_normals[face].copy()  # FACE rows keep the face normal
        for code, column in ((VERT_A, 0), (VERT_B, 1), (VERT_C, 2)):
            m = feature == code
            out[m] = self.vertex_normals[f[m, column]]
        for code, column in ((EDGE_AB, 0), (EDGE_AC, 1), (EDGE_BC, 2)):
            m = feature == code
            out[m] = self.edge_normals[e[m, column]]
        return out

    def query(self, points: np.ndarray):
        """Signed distance (N,) float64 and closest surface points (N, 3) float64."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        near = self.proximity.query(pts)
        normal = self.pseudo_normals(near.face, near.feature)
        side = np.einsum("ij,ij->i", pts - near.point, normal)
        return np.where(side < 0, -near.distance, near.distance), near.point

    def signed_distance(self, points: np.ndarray, band: float | None = None) -> np.ndarray:
        """Signed distance (N,) float64 of (N, 3) points, clamped to [-band, band] if given.

        With a band, points are first grouped into cubes of side `band`: where a cube
        centre c is farther than band + |x - c| from the surface, x is outside the band too
        (the distance is 1-Lipschitz) and gets +-band with c's sign, without a query. This
        skips the (slow) far points of a bounding-box grid; the result is exact either way.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if band is None or len(pts) < 4096:
            sdf = self.query(pts)[0]
            return sdf if band is None else np.clip(sdf, -band, band)
        band = float(band)
        cell = np.floor(pts / band).astype(np.int64)
        keys, inverse = np.unique(cell, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        centre_sdf = self.query((keys + 0.5) * band)[0]
        offset = np.linalg.norm(pts - (keys[inverse] + 0.5) * band, axis=1)
        sdf = np.where(centre_sdf[inverse] < 0, -band, band)
        todo = np.abs(centre_sdf[inverse]) - offset < band
        sdf[todo] = np.clip(self.query(pts[todo])[0], -band, band)
        return sdf

    def __call__(self, points, band: float | None = None):
        """Signed distance of (N, 3) points (see `signed_distance`); a tensor input gives a
        (N,) float32 tensor on its device, an array input a float64 array."""
        if isinstance(points, torch.Tensor):
            sdf = self.signed_distance(points.detach().cpu().numpy(), band)
            return torch.as_tensor(sdf, dtype=torch.float32, device=points.device)
        return self.signed_distance(points, band)
