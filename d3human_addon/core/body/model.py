"""The body-model interface every backend (anny, SMPL, SMPL-X) implements.

Conventions (docs/conventions.md): world is Z up, metres, right-handed. A pose is a
per-frame tensor in the backend's own parameterization; `forward` turns (shape, pose,
translation) into posed vertices and one rigid 4x4 transform per bone that maps a
canonical (rest) point to its posed position, so that `skin` can move any mesh that
carries skinning weights over the same bones.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class BodyOutput:
    """Result of `BodyModel.forward`.

    verts: (B, V, 3) float32, metres, world space, posed.
    bone_transforms: (B, J, 4, 4) float32; maps canonical points to posed world points
        (already includes the inverse rest transform), so LBS is sum_j w_j * T_j @ x.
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
        faces: (F, 3) int64 tensor, template triangles (quads split).
    """

    name: str
    bone_names: list[str]
    parents: torch.Tensor
    faces: torch.Tensor

    @abstractmethod
    def default_shape(self) -> torch.Tensor:
        """Shape parameters of an average person: (S,) float32."""

    @abstractmethod
    def rest_pose(self, batch: int = 1) -> torch.Tensor:
        """Pose parameters of the canonical (rest) pose, batched: (B, ...) float32."""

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

    @staticmethod
    def skin(points: torch.Tensor, weights: torch.Tensor,
             bone_transforms: torch.Tensor) -> torch.Tensor:
        """Linear blend skinning of arbitrary canonical points.

        Args:
            points: (P, 3) or (B, P, 3) float32, canonical space.
            weights: (P, J) float32 dense weights, rows summing to 1.
            bone_transforms: (B, J, 4, 4) float32 from `forward`.
        Returns:
            (B, P, 3) float32 posed points.
        """
        if points.dim() == 2:
            points = points.unsqueeze(0).expand(bone_transforms.shape[0], -1, -1)
        blended = torch.einsum("pj,bjrc->bprc", weights, bone_transforms[:, :, :3, :])
        return torch.einsum("bprc,bpc->bpr", blended[..., :3], points) + blended[..., 3]
