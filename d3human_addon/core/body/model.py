"""The body-model interface every backend (anny, SMPL, SMPL-X) implements.

Conventions (docs/conventions.md): world is Z up, metres, right-handed. A pose is a
per-frame tensor in the backend's own parameterization; `forward` turns (shape, pose,
translation) into posed vertices and one rigid 4x4 transform per bone that maps a
canonical (rest) point to its posed position, so that `skin` can move any mesh that
carries skinning weights over the same bones.

Contract shared by every backend: `forward(shape, rest_pose(shape=shape))` returns the
vertices of `canonical(shape)` and identity bone transforms, so canonical space is the
space `skin` starts from.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch

from .lbs import linear_blend_skinning


@dataclass(frozen=True)
class BodyOutput:
    """Result of `BodyModel.forward`.

    verts: (B, V, 3) float32, metres, world space, posed.
    bone_transforms: (B, J, 4, 4) float32; maps canonical points to posed world points
        (already includes the inverse rest transform and the translation), so LBS is
        sum_j w_j * T_j @ x.
    joints: (B, J, 3) float32, posed joint (bone head) positions, world space.
    """

    verts: torch.Tensor
    bone_transforms: torch.Tensor
    joints: torch.Tensor


class BodyModel(ABC):
    """A parametric body: canonical template, skeleton, skinning weights, shape, pose.

    Attributes every backend sets:
        name: "anny" | "smpl" | "smplx".
        bone_names: list[str] of length J, readable bone names.
        parents: (J,) int64 tensor, parent index per bone, -1 for the root.
        faces: (F, 3) int64 tensor, template triangles (quads split), every component
            (eyes, teeth included); see `shell_faces` for the outer surface only.
        device: torch.device the tensors live on.
    """

    name: str
    bone_names: list[str]
    parents: torch.Tensor
    faces: torch.Tensor
    device: torch.device

    @property
    def num_bones(self) -> int:
        return len(self.bone_names)

    @abstractmethod
    def default_shape(self) -> torch.Tensor:
        """Shape parameters of the model's default person: (S,) float32."""

    @abstractmethod
    def rest_pose(self, batch: int = 1, shape: torch.Tensor | None = None) -> torch.Tensor:
        """Pose parameters of the canonical (rest) pose, batched: (B, ...) float32.

        Args:
            batch: B.
            shape: (S,) float32; the rest pose of some parameterizations (anny's) depends on
                the shape. None means `default_shape()`.
        """

    @abstractmethod
    def canonical(self, shape: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Canonical (rest-pose) surface and joints for a shape.

        Args:
            shape: (S,) float32 shape parameters.
        Returns:
            verts: (V, 3) float32, metres, canonical space.
            joints: (J, 3) float32, rest joint (bone head) positions, canonical space.
        """

    @abstractmethod
    def skinning_weights(self) -> torch.Tensor:
        """Per-template-vertex bone weights: (V, J) float32, rows sum to 1."""

    @abstractmethod
    def forward(self, shape: torch.Tensor, pose: torch.Tensor,
                translation: torch.Tensor | None = None) -> BodyOutput:
        """Pose the body.

        Args:
            shape: (S,) float32 shape parameters (shared by the batch).
            pose: (B, ...) float32 pose parameters in the backend's parameterization.
            translation: optional (B, 3) float32, metres, added in world space.
        """

    @abstractmethod
    def check_motion(self, motion: Mapping[str, np.ndarray], source: str = "motion.npz") -> None:
        """Raise InputError (naming `source`) unless `motion` fits this model (DESIGN.md §3)."""

    @abstractmethod
    def params_from_motion(self, motion: Mapping[str, np.ndarray],
                           source: str = "motion.npz") -> dict[str, torch.Tensor]:
        """Checked motion.npz arrays -> keyword arguments of `forward` for every frame.

        Returns a dict with at least "shape" (S,), "pose" (N, ...) and "translation" (N, 3)
        float32 tensors on `self.device`, so that `self.forward(**params)` poses all frames.
        """

    def shell_faces(self) -> torch.Tensor:
        """Faces of the largest connected component (the outer skin): (F', 3) int64.

        Indexes the full vertex array (inner parts such as eyeballs and teeth are left out,
        their vertices unused). Use it for signed distances and body completion.
        """
        cached = getattr(self, "_shell_faces_cache", None)
        if cached is None:
            cached = largest_component_faces(self.faces)
            self._shell_faces_cache = cached
        return cached

    # Linear blend skinning of any canonical points (dense or sparse weights) over the
    # transforms of `forward`: `core.body.lbs.linear_blend_skinning`, the one implementation.
    skin = staticmethod(linear_blend_skinning)


def largest_component_faces(faces: torch.Tensor) -> torch.Tensor:
    """The faces of the connected component (by shared vertices) with the most faces.

    Args:
        faces: (F, 3) int64.
    Returns:
        (F', 3) int64, a subset of the rows of `faces`, same vertex indices.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = faces.detach().cpu().numpy()
    n = int(f.max()) + 1 if len(f) else 0
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    face_label = labels[f[:, 0]]
    keep = face_label == np.bincount(face_label).argmax()
    return faces[torch.from_numpy(keep).to(faces.device)]
