"""The default body model: anny (NAVER, Apache-2.0 code, CC0 MakeHuman data).

What we take from anny and what we do ourselves:
- anny gives the rest (A-pose) surface and skeleton for a phenotype, and its forward
  kinematics for a "local-ref" pose (`get_rest_model`, `get_bone_transforms`).
- We skin with our own LBS (`BodyModel.skin`) on anny's dense weights, so a garment skinned
  with transferred weights moves exactly like the body.

anny's conventions (checked in tests/core/body/test_anny_backend.py):
- canonical space: Z up, metres, facing -Y, the person's left on +X, origin near the pelvis
  (feet at about z = -0.8 m); 13718 vertices, 27420 triangles in 4 closed components
  (skin, two eyeballs, teeth/tongue); 104 bones, parents before children, root first.
- shape: the phenotype, 6 values in [0, 1] ordered as `phenotype_labels`
  (gender, age, muscle, weight, height, proportions); 0.5 everywhere is anny's default
  person (1.63 m, a teenager: age 2/3 is a young adult, 1 old, 0 a baby).
- pose: (B, 104, 4, 4) "local-ref" deltas. Identity deltas give anny's *reference* pose,
  not the rest A-pose, so the rest pose depends on the shape: use `rest_pose(shape=...)`,
  or build poses with `pose_from_*`, which compose rotations on top of it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch

from ..errors import ConfigError, InputError
from .model import BodyModel, BodyOutput
from .motion import validate_motion
from .rotations import axis_angle_to_matrix, euler_to_matrix, rigid

PHENOTYPE_LABELS = ("gender", "age", "muscle", "weight", "height", "proportions")
NUM_BONES = 104


class AnnyBody(BodyModel):
    """anny as a `BodyModel`: float32 torch, batched, differentiable in shape and pose.

    Args:
        device: torch device for every tensor.
    The first construction on a machine builds anny's data (about a minute, ~0.8 GB under
    `~/.cache/anny`, or `ANNY_CACHE_DIR`); later ones load it in about a second.
    """

    name = "anny"

    def __init__(self, device: str | torch.device = "cpu"):
        import anny

        # Dense LBS: our own skinning is used for output, anny's "lbs" only avoids warp.
        model = anny.Anny(skinning_method="lbs", pose_parameterization="local-ref")
        self._anny = model.to(device=device, dtype=torch.float32)
        self.device = torch.device(device)
        self.phenotype_labels = list(model.phenotype_labels)
        if tuple(self.phenotype_labels) != PHENOTYPE_LABELS or model.bone_count != NUM_BONES:
            raise ConfigError(
                f"anny {getattr(anny, '__version__', '?')} has phenotypes {self.phenotype_labels} "
                f"and {model.bone_count} bones; d3human expects {list(PHENOTYPE_LABELS)} and "
                f"{NUM_BONES} bones (anny 0.6.2)")
        self.bone_names = list(model.bone_labels)
        self.parents = torch.tensor(model.bone_parents, dtype=torch.int64, device=self.device)
        self.faces = model.faces.to(device=self.device, dtype=torch.int64)
        self._weights = self._anny.dense_vertex_bone_weights.to(torch.float32)
        # The parent index of each bone, the root's being itself.
        self._parent_or_self = self.parents.clamp_min(0)
        self._rest_cache: dict[tuple, dict[str, torch.Tensor]] = {}

    # ---- shape ----------------------------------------------------------------------------
    def default_shape(self) -> torch.Tensor:
        return torch.full((len(PHENOTYPE_LABELS),), 0.5, dtype=torch.float32, device=self.device)

    def _phenotype(self, shape: torch.Tensor | None) -> torch.Tensor:
        if shape is None:
            shape = self.default_shape()
        shape = torch.as_tensor(shape, dtype=torch.float32, device=self.device)
        if shape.shape[-1:] != (len(PHENOTYPE_LABELS),) or shape.dim() not in (1, 2):
            raise InputError(f"anny shape must be (6,) or (B, 6) phenotype values "
                             f"{list(PHENOTYPE_LABELS)}, got {tuple(shape.shape)}")
        return shape.reshape(-1, len(PHENOTYPE_LABELS))

    def _rest(self, shape: torch.Tensor | None) -> dict[str, torch.Tensor]:
        """anny's rest model: rest_vertices (B, V, 3), rest_bone_heads (B, J, 3),
        rest_bone_poses (B, J, 4, 4), B = 1 for a (6,) shape; plus "rest_pose" (B, J, 4, 4),
        the local-ref pose parameters of the rest pose.

        Memoized per phenotype value unless gradients must flow into the shape: the
        phenotype blend and anny's orientation fit cost more than a whole LBS.
        """
        phen = self._phenotype(shape)
        tracked = torch.is_grad_enabled() and phen.requires_grad
        key = None if tracked else (tuple(phen.shape), phen.detach().cpu().numpy().tobytes())
        cached = self._rest_cache.get(key) if key is not None else None
        if cached is not None:
            return cached
        with torch.set_grad_enabled(tracked):
            empty = phen.new_zeros(phen.shape[0], 0)
            # Pinned to anny 0.6.2 internals; the only private call we make.
            coeffs = self._anny._get_phenotype_blendshape_coefficients(phen, empty, empty)
            rest = dict(self._anny.get_rest_model(coeffs))
            poses = rest["rest_bone_poses"]
            rest["rest_pose"] = self._anny.get_pose_parameterization(
                {"rest_bone_poses": poses, "bone_poses": poses}, "local-ref")
        if key is not None:
            if len(self._rest_cache) >= 16:
                self._rest_cache.pop(next(iter(self._rest_cache)))
            self._rest_cache[key] = rest
        return rest

    def canonical(self, shape: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        rest = self._rest(shape)  # memoized: hand out copies
        return rest["rest_vertices"][0].clone(), rest["rest_bone_heads"][0].clone()

    def skinning_weights(self) -> torch.Tensor:
        return self._weights

    def standing_translation(self, shape: torch.Tensor | None = None) -> torch.Tensor:
        """(3,) float32 metres: the root translation that stands the rest body on z = 0."""
        verts = self._rest(shape)["rest_vertices"][0]
        return torch.stack([verts.new_zeros(()), verts.new_zeros(()), -verts[:, 2].min()])

    # ---- pose -----------------------------------------------------------------------------
    def rest_pose(self, batch: int = 1, shape: torch.Tensor | None = None) -> torch.Tensor:
        return self._rest(shape)["rest_pose"].expand(batch, -1, -1, -1).clone()

    def bone_index(self, name: str) -> int:
        """Index of a bone by anny label; InputError listing similar labels otherwise."""
        try:
            return self.bone_names.index(name)
        except ValueError:
            stem = name.split(".")[0][:5].lower()
            similar = [b for b in self.bone_names if b.lower().startswith(stem)][:8]
            raise InputError(f"anny has no bone {name!r}; similar: {similar or self.bone_names[:8]}")

    def pose_from_rotations(self, rotations: torch.Tensor,
                            root_translation: torch.Tensor | None = None,
                            shape: torch.Tensor | None = None,
                            base: torch.Tensor | None = None) -> torch.Tensor:
        """Compose per-bone rotations onto a pose (differentiable).

        Args:
            rotations: (B, J, 3, 3) float32. Bone c >= 1 turns by rotations[:, c] about its
                head, in world axes as carried by its parent's motion (plain world axes when
                every ancestor is at rest), like SMPL's local rotations. rotations[:, 0]
                turns the whole body about the root bone's head.
            root_translation: optional (B, 3) float32 metres, world displacement of the
                root head (added after the root rotation).
            shape: (6,) phenotype; None = `default_shape()`.
            base: optional (B or 1, J, 4, 4) local-ref pose to compose onto; None = rest pose.
        Returns:
            (B, J, 4, 4) float32 local-ref pose.
        """
        rest = self._rest(shape)
        if rest["rest_bone_poses"].shape[0] != 1:
            raise InputError("anny pose helpers take one (6,) phenotype, not one per frame")
        poses = rest["rest_bone_poses"]
        if base is None:
            base = rest["rest_pose"][:1]
        batch = rotations.shape[0]
        base = base.expand(batch, -1, -1, -1)
        ref = self._anny.reference_bone_orientations
        rest_rot = poses[0, :, :3, :3]
        ref = rest_rot if ref is None else ref.to(rest_rot)
        # A_p = U_p R_p^T takes the parent's rest frame to its reference frame.
        a = ref @ rest_rot.transpose(-1, -2)
        a_p = a[self._parent_or_self]
        child_rot = a_p @ rotations @ a_p.transpose(-1, -2) @ base[..., :3, :3]
        # Root: W0 = [R | t + h - R h] W0_base, W0 = [U0^T|0] D0 [U0|0] in local-ref.
        u0 = rigid(ref[0], ref.new_zeros(3))
        w0 = u0.transpose(-1, -2) @ base[:, 0] @ u0
        head = w0[:, :3, 3]
        r0 = rotations[:, 0]
        t = head - (r0 @ head[..., None]).squeeze(-1)
        if root_translation is not None:
            t = t + torch.as_tensor(root_translation, dtype=t.dtype, device=t.device).reshape(-1, 3)
        d0 = u0 @ (rigid(r0, t) @ w0) @ u0.transpose(-1, -2)
        children = torch.cat([child_rot[:, 1:], base[:, 1:, :3, 3:]], dim=-1)
        bottom = base[:, 1:, 3:, :]
        return torch.cat([d0[:, None], torch.cat([children, bottom], dim=-2)], dim=1)

    def pose_from_axis_angle(self, axis_angle: torch.Tensor,
                             root_translation: torch.Tensor | None = None,
                             shape: torch.Tensor | None = None,
                             base: torch.Tensor | None = None) -> torch.Tensor:
        """`pose_from_rotations` with (B, J, 3) axis-angle rotations (radians)."""
        if axis_angle.dim() != 3 or axis_angle.shape[1:] != (self.num_bones, 3):
            raise InputError(f"anny axis-angle pose must be (B, {self.num_bones}, 3), "
                             f"got {tuple(axis_angle.shape)}")
        return self.pose_from_rotations(axis_angle_to_matrix(axis_angle), root_translation,
                                        shape, base)

    def pose_from_euler(self, angles_deg: Mapping[str, Sequence[float]],
                        root_translation: Sequence[float] | torch.Tensor | None = None,
                        shape: torch.Tensor | None = None, order: str = "XYZ",
                        base: torch.Tensor | None = None) -> torch.Tensor:
        """Pose from a few named bone rotations, e.g. {"upperarm01.L": (0, 60, 0)}.

        Args:
            angles_deg: bone label -> Euler angles (rx, ry, rz) in degrees, Blender's `order`
                convention; "root" turns the whole body about the root head. Unnamed bones
                keep their `base` (rest) rotation.
            root_translation: (3,) metres, world displacement of the root head.
        Returns:
            (1, J, 4, 4) float32 local-ref pose.
        """
        euler = torch.zeros(1, self.num_bones, 3, dtype=torch.float32, device=self.device)
        for bone, angles in angles_deg.items():
            euler[0, self.bone_index(bone)] = torch.as_tensor(angles, dtype=torch.float32)
        rotations = euler_to_matrix(torch.deg2rad(euler), order)
        if root_translation is not None:
            root_translation = torch.as_tensor(root_translation, dtype=torch.float32,
                                               device=self.device).reshape(1, 3)
        return self.pose_from_rotations(rotations, root_translation, shape, base)

    # ---- forward --------------------------------------------------------------------------
    def bone_transforms(self, shape: torch.Tensor, pose: torch.Tensor) -> tuple[
            torch.Tensor, torch.Tensor, torch.Tensor]:
        """anny's kinematics: rest vertices (V, 3) or (B, V, 3), canonical->posed transforms
        (B, J, 4, 4), posed bone poses (B, J, 4, 4)."""
        if pose.dim() != 4 or pose.shape[1:] != (self.num_bones, 4, 4):
            raise InputError(f"anny pose must be (B, {self.num_bones}, 4, 4) local-ref "
                             f"transforms, got {tuple(pose.shape)}")
        rest = self._rest(shape)
        transforms, poses = self._anny.get_bone_transforms(
            pose.to(torch.float32), rest["rest_bone_poses"], pose_parameterization="local-ref")
        verts = rest["rest_vertices"]
        return (verts[0] if verts.shape[0] == 1 else verts), transforms, poses

    def forward(self, shape: torch.Tensor, pose: torch.Tensor,
                translation: torch.Tensor | None = None) -> BodyOutput:
        """Pose anny with our LBS.

        Args:
            shape: (6,) float32 phenotype in [0, 1] (or (B, 6), one per frame).
            pose: (B, 104, 4, 4) float32 local-ref pose.
            translation: optional (B, 3) float32 metres, added in world space.
        Returns:
            BodyOutput with verts (B, 13718, 3), bone_transforms and joints (B, 104, ...).
        """
        rest_verts, transforms, poses = self.bone_transforms(shape, pose)
        if translation is not None:
            offset = torch.zeros_like(transforms[:, :1])
            offset[..., :3, 3] = torch.as_tensor(translation, dtype=transforms.dtype,
                                                 device=transforms.device).reshape(-1, 1, 3)
            transforms = transforms + offset
            joints = poses[..., :3, 3] + offset[..., :3, 3]
        else:
            joints = poses[..., :3, 3]
        verts = self.skin(rest_verts, self._weights, transforms)
        return BodyOutput(verts=verts, bone_transforms=transforms, joints=joints)

    # ---- motion.npz -----------------------------------------------------------------------
    def check_motion(self, motion: Mapping[str, np.ndarray], source: str = "motion.npz") -> None:
        validate_motion(motion, source)
        if str(motion["body_model"]) != "anny":
            raise InputError(f"{source}: body_model is {str(motion['body_model'])!r}, "
                             "this is the anny body model")
        labels = [str(x) for x in np.asarray(motion["bone_labels"]).tolist()]
        if labels != self.bone_names:
            first = next(i for i, (a, b) in enumerate(zip(labels, self.bone_names)) if a != b)
            raise InputError(f"{source}: bone_labels differ from anny's at index {first} "
                             f"({labels[first]!r} vs {self.bone_names[first]!r}); the file was "
                             "written for another anny rig or version")

    def params_from_motion(self, motion: Mapping[str, np.ndarray],
                           source: str = "motion.npz") -> dict[str, torch.Tensor]:
        self.check_motion(motion, source)
        pose = torch.as_tensor(np.asarray(motion["pose"], dtype=np.float32), device=self.device)
        return {
            "shape": torch.as_tensor(np.asarray(motion["phenotype"], dtype=np.float32),
                                     device=self.device),
            "pose": pose,
            "translation": pose.new_zeros(pose.shape[0], 3),
        }
