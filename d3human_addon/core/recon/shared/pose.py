"""Per-frame refinement of the input motion: residual joint rotations, root translation, shape.

Input motion comes from a pose estimator and is noisy by a few degrees on every joint; a
template fitted to such poses averages the errors into the surface. Refining the root and the
major joints per frame, from the first step on, is what decides the accuracy (DESIGN.md §4).

Residuals are axis-angle deltas (radians) composed on the left of each refined bone's rotation
in the motion, in the body model's own convention (anny: `pose_from_rotations` with the motion
as base; SMPL family: local axis-angle), plus a world-space root translation (metres) and an
optional shape delta. All start at zero, so step 0 reproduces the input motion exactly.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ...body.model import BodyModel
from ...body.motion import load_motion, save_motion
from ...body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from ...errors import ConfigError
from ...io.layout import MOTION_NPZ
from ...io.result import BONES_NPZ, write_bones

# Typical estimator errors, the units of `MotionRefiner.prior`.
ROTATION_SIGMA = 0.05      # radians (about 3 degrees)
TRANSLATION_SIGMA = 0.01   # metres
SHAPE_SIGMA = 0.05         # shape parameter units


class MotionRefiner(torch.nn.Module):
    """Learnable residuals on top of a sequence's motion.

    Args:
        body: the BodyModel the motion is for.
        params: `body.params_from_motion(...)`: shape (S,), pose (N, ...), translation (N, 3).
        bones: names of the bones refined per frame besides the root (bone 0).
        refine_pose, refine_translation, refine_shape: which residuals are learnable (the
            others stay zero and get no gradient).
    Attributes:
        rotation: (N, K, 3) float32 radians, K = 1 + len(bones), root first.
        translation: (N, 3) float32 metres, world space.
        shape_delta: (S,) float32, added to the input shape.
    """

    def __init__(self, body: BodyModel, params: dict, bones: tuple[str, ...],
                 refine_pose: bool = True, refine_translation: bool = True,
                 refine_shape: bool = False):
        super().__init__()
        self.body = body
        self.base_shape = params["shape"].detach().float()
        self.base_pose = params["pose"].detach().float()
        self.base_translation = params["translation"].detach().float()
        missing = [b for b in bones if b not in body.bone_names]
        if missing:
            raise ConfigError(f"refine bones {missing} are not bones of the {body.name} model; "
                              f"edit refine.*_bones in profiles.toml")
        self.bone_idx = torch.tensor([0] + [body.bone_names.index(b) for b in bones],
                                     dtype=torch.int64)
        n, device = self.base_pose.shape[0], self.base_pose.device
        self._matrix_pose = hasattr(body, "pose_from_rotations")
        if not self._matrix_pose and self.base_pose.dim() != 3:
            raise ConfigError(f"pose refinement needs (N, J, 3) axis-angle poses or a body model "
                              f"with pose_from_rotations; {body.name} gave "
                              f"{tuple(self.base_pose.shape)}")
        # On the motion's device: the residuals are indexed by, and added to, its tensors.
        self.rotation = torch.nn.Parameter(torch.zeros(n, len(self.bone_idx), 3, device=device),
                                           requires_grad=refine_pose)
        self.translation = torch.nn.Parameter(torch.zeros(n, 3, device=device),
                                              requires_grad=refine_translation)
        self.shape_delta = torch.nn.Parameter(torch.zeros_like(self.base_shape),
                                              requires_grad=refine_shape)

    @property
    def frames(self) -> int:
        return int(self.base_pose.shape[0])

    def shape(self) -> torch.Tensor:
        """(S,) float32 refined shape parameters."""
        return self.base_shape + self.shape_delta

    def pose(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Refined pose and translation of `frames` ((B,) int64), in the body's parameterization.

        Returns:
            pose: (B, ...) float32 like params["pose"]; translation: (B, 3) float32 metres.
        """
        frames = frames.to(self.base_pose.device)
        trans = self.base_translation[frames]
        if self._matrix_pose:
            base = self.base_pose[frames]
            b, j = base.shape[0], self.body.num_bones
            rot = torch.eye(3, device=base.device).expand(b, j, 3, 3).clone()
            rot[:, self.bone_idx] = axis_angle_to_matrix(self.rotation[frames])
            pose = self.body.pose_from_rotations(rot, self.translation[frames], self.shape(), base)
            return pose, trans
        return matrix_to_axis_angle(self._local_rotations(frames)), trans + self.translation[frames]

    def _local_rotations(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, J, 3, 3) refined local rotations of `frames`, for axis-angle (SMPL-family)
        motions: each refined bone's residual composed on the left of its input rotation."""
        local = axis_angle_to_matrix(self.base_pose[frames]).clone()
        delta = axis_angle_to_matrix(self.rotation[frames])             # (B, K, 3, 3)
        local[:, self.bone_idx] = delta @ local[:, self.bone_idx]
        return local

    def bone_transforms(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, J, 4, 4) float32 canonical -> posed world transforms of `frames` (for LBS)."""
        pose, trans = self.pose(frames)
        shape = self.shape()
        if hasattr(self.body, "bone_transforms"):
            _, transforms, _ = self.body.bone_transforms(shape, pose)
            offset = torch.zeros_like(transforms[:, :1])
            offset[..., :3, 3] = trans.reshape(-1, 1, 3)
            return transforms + offset
        return self.body.forward(shape, pose, trans).bone_transforms

    def prior(self) -> torch.Tensor:
        """Gaussian prior on the residuals, in units of typical estimator errors
        (ROTATION_SIGMA radians, TRANSLATION_SIGMA metres, SHAPE_SIGMA): keeps the degrees of
        freedom the images do not see where the estimator put them."""
        return ((self.rotation / ROTATION_SIGMA) ** 2).mean() \
            + ((self.translation / TRANSLATION_SIGMA) ** 2).mean() \
            + ((self.shape_delta / SHAPE_SIGMA) ** 2).mean()

    def smoothness(self, rotation_sigma: float, translation_sigma: float) -> torch.Tensor:
        """Temporal smoothness of the refined motion over every frame: the mean squared
        angular acceleration of each refined bone's local rotation, in units of
        `rotation_sigma` radians per frame^2, plus the root's squared acceleration in units of
        `translation_sigma` metres per frame^2.

        Accelerations of rotations, not of joint positions: a steady turn or walk has
        constant angular and root velocities (zero here), whereas its joints accelerate
        towards the axis; an estimator's per-frame jitter has accelerations of several
        degrees. Frames are taken as evenly spaced. 0 for fewer than 3 frames.
        """
        n = self.frames
        if n < 3:
            return self.rotation.sum() * 0.0
        frames = torch.arange(n, device=self.base_pose.device)
        if self._matrix_pose:
            pose, trans = self.pose(frames)
            rot = pose[:, self.bone_idx, :3, :3]
            root = pose[:, 0, :3, 3] + trans
        else:
            rot = self._local_rotations(frames)[:, self.bone_idx]
            root = self.base_translation + self.translation
        step = rot[1:] @ rot[:-1].transpose(-1, -2)                 # frame-to-frame turns
        # |A - B|_F^2 / 2 is the squared angle between two nearby rotations.
        angular = ((step[1:] - step[:-1]) ** 2).sum((-2, -1)) * 0.5
        linear = ((root[2:] - 2.0 * root[1:-1] + root[:-2]) ** 2).sum(-1)
        return angular.mean() / rotation_sigma ** 2 + linear.mean() / translation_sigma ** 2

    @torch.no_grad()
    def motion_arrays(self, original: dict) -> dict:
        """Every frame's refined motion as the keys of the body model's motion.npz
        (DESIGN.md section 3); keys the refinement does not touch are kept from `original`
        (the motion.npz it started from)."""
        pose, trans = self.pose(torch.arange(self.frames, device=self.base_pose.device))
        pose, trans = pose.cpu().numpy(), trans.cpu().numpy()
        shape = self.shape().cpu().numpy()
        if self.body.name == "anny":
            return {"bone_labels": list(self.body.bone_names), "phenotype": shape, "pose": pose}
        out = {k: v for k, v in original.items() if k != "body_model"}
        if self.body.name == "smpl":
            out.update(betas=shape, poses=pose.reshape(len(pose), -1), trans=trans)
        else:
            pose = pose.reshape(len(pose), -1, 3)
            out.update(betas=shape, global_orient=pose[:, 0],
                       body_pose=pose[:, 1:22].reshape(len(pose), -1), transl=trans)
        return out

    @torch.no_grad()
    def all_bone_transforms(self) -> torch.Tensor:
        """(N, J, 4, 4) float32 bone transforms of every frame, detached."""
        return self.bone_transforms(torch.arange(self.frames,
                                                 device=self.base_pose.device)).detach()


def write_motion(result_dir: Path, body_model: str, arrays: dict,
                 transforms: torch.Tensor) -> None:
    """motion.npz (`arrays`, the body model's keys) and bones.npz ((N, J, 4, 4))."""
    save_motion(result_dir / "motion.npz", body_model, **arrays)
    write_bones(result_dir, transforms.detach().double().cpu().numpy())


@torch.no_grad()
def add_missing_bones(result_dir: Path, body: BodyModel) -> bool:
    """Write bones.npz into a stage-1 result folder made before it was stored, from its own
    motion.npz posed by `body` (InputError naming motion.npz when that is missing or bad);
    True when it wrote one. Lets an older result go on to stage
    2 and build a scene without running stage 1 again."""
    result_dir = Path(result_dir)
    if (result_dir / BONES_NPZ).is_file():
        return False
    params = body.params_from_motion(load_motion(result_dir / MOTION_NPZ),
                                     str(result_dir / MOTION_NPZ))
    write_bones(result_dir, body.forward(**params).bone_transforms.double().cpu().numpy())
    return True
