"""Per-frame refinement of the input motion: residual joint rotations, root translation, shape.

Input motion comes from a pose estimator and is noisy by a few degrees on every joint; a
template fitted to such poses averages the errors into the surface. Refining the root and the
major bones per frame (`refined_bones`), from the first step on, is what decides the accuracy
(DESIGN.md §4).

Residuals are axis-angle deltas (radians) composed on the left of each refined bone's rotation
in the motion, in the body model's own convention (anny: `pose_from_rotations` with the motion
as base; SMPL family: local axis-angle), plus a world-space root translation (metres) and an
optional shape delta. All start at zero, so step 0 reproduces the input motion exactly.

With `knot_spacing` > 0 the rotation and translation residuals are a uniform cubic B-spline
over time (a control point every `knot_spacing` frames) plus a per-frame part that the prior
holds FREE_PRIOR times tighter: a step that draws a few frames then moves the spline, which
corrects the frames between them too, so on a long clip every frame improves at every step
while a frame whose error is its own can still leave the spline.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ...body.model import BodyModel
from ...body.motion import load_motion, save_motion
from ...body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from ...body.skeleton_layout import skeleton_layout
from ...errors import ConfigError
from ...io.layout import MOTION_NPZ
from ...io.result import BONES_NPZ, write_bones

# Typical estimator errors, the units of `MotionRefiner.prior`.
ROTATION_SIGMA = 0.05      # radians (about 3 degrees)
TRANSLATION_SIGMA = 0.01   # metres
SHAPE_SIGMA = 0.05         # shape parameter units
# With a spline, the per-frame part of a residual costs this many times more (sigma / 4)
# and moves FREE_SCALE times as fast (it is stored divided by FREE_SCALE: Adam's steps
# have the same size in every parameter), so the spline takes what frames share.
FREE_PRIOR = 15.0
FREE_SCALE = 0.1


def refined_bones(body: BodyModel, refine) -> tuple[str, ...]:
    """Names of the bones refined besides the root, for `refine` (the stage-1 RefineSettings):
    with bone_set "major" its list for the body model ("smplx" shares SMPL's body joints);
    with "body" every bone of the skeleton's body that carries skin weight, found from the
    hierarchy (`SkeletonLayout.limb_bones`: fingers, toes and face excepted)."""
    if refine.bone_set == "major":
        return refine.anny_bones if body.name == "anny" else refine.smpl_bones
    with torch.no_grad():
        _, joints = body.canonical(body.default_shape())
        weighted = body.skinning_weights().sum(0) > 0
    layout = skeleton_layout(list(body.bone_names), body.parents.cpu().numpy(),
                             joints.cpu().numpy(), source=f"the {body.name} model")
    return tuple(body.bone_names[j] for j in layout.limb_bones() if j != 0 and weighted[j])


def knot_spacing(knots_per_second: float, fps: float) -> float:
    """Frames between spline knots for `knots_per_second` at `fps` (at least one frame:
    a sparse clip gets a knot per frame); 0 when knots_per_second is 0 (no spline)."""
    if knots_per_second <= 0:
        return 0.0
    return max(float(fps) / knots_per_second, 1.0)


def spline_basis(frames: int, spacing: float, device=None) -> torch.Tensor:
    """(N, C) float32 uniform cubic B-spline basis: row n weighs the C control points at
    frame n, with knots every `spacing` frames (C = floor((N - 1) / spacing) + 4). Rows
    sum to 1 and each touches 4 controls, so a control moves the frames of 4 spans."""
    t = torch.arange(frames, dtype=torch.float64) / spacing
    span = torch.floor(t).long()
    u = t - span
    weights = torch.stack([(1 - u) ** 3, 3 * u ** 3 - 6 * u ** 2 + 4,
                           -3 * u ** 3 + 3 * u ** 2 + 3 * u + 1, u ** 3], dim=1) / 6
    count = int(span.max()) + 4 if frames else 4
    basis = torch.zeros(frames, count, dtype=torch.float64)
    basis.scatter_(1, span[:, None] + torch.arange(4), weights)
    return basis.float().to(device)


class MotionRefiner(torch.nn.Module):
    """Learnable residuals on top of a sequence's motion.

    Args:
        body: the BodyModel the motion is for.
        params: `body.params_from_motion(...)`: shape (S,), pose (N, ...), translation (N, 3).
        bones: names of the bones refined per frame besides the root (bone 0).
        refine_pose, refine_translation, refine_shape: which residuals are learnable (the
            others stay zero and get no gradient).
        knot_spacing: frames between the spline's control points; 0: per-frame only.
        frame_prior: how much of `prior` the frame-to-frame part of the residuals pays
            (1: all of it, like the clip's mean; 0: only the mean is held).
    Attributes:
        rotation: (N, K, 3) float32 radians, K = 1 + len(bones), root first (with a
            spline: the per-frame part divided by FREE_SCALE).
        translation: (N, 3) float32 metres, world space (likewise).
        rotation_knots (C, K, 3), translation_knots (C, 3): the spline's control points,
            None without one.
        shape_delta: (S,) float32, added to the input shape.
    """

    def __init__(self, body: BodyModel, params: dict, bones: tuple[str, ...],
                 refine_pose: bool = True, refine_translation: bool = True,
                 refine_shape: bool = False, knot_spacing: float = 0.0,
                 frame_prior: float = 1.0):
        super().__init__()
        self.body = body
        self.frame_prior = float(frame_prior)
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
        self.basis = spline_basis(n, knot_spacing, device) if knot_spacing > 0 else None
        knots = None if self.basis is None else self.basis.shape[1]
        self.rotation_knots = None if knots is None else torch.nn.Parameter(
            torch.zeros(knots, len(self.bone_idx), 3, device=device), requires_grad=refine_pose)
        self.translation_knots = None if knots is None else torch.nn.Parameter(
            torch.zeros(knots, 3, device=device), requires_grad=refine_translation)

    def rotation_parameters(self) -> list[torch.nn.Parameter]:
        """The tensors the rotation residuals are made of (for the optimiser)."""
        return [self.rotation] + ([] if self.rotation_knots is None else [self.rotation_knots])

    def translation_parameters(self) -> list[torch.nn.Parameter]:
        return [self.translation] + ([] if self.translation_knots is None
                                     else [self.translation_knots])

    def rotation_residual(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, K, 3) radians: the residuals of `frames`, spline plus per-frame part."""
        if self.basis is None:
            return self.rotation[frames]
        return FREE_SCALE * self.rotation[frames] + torch.einsum("bc,ckd->bkd", self.basis[frames],
                                                    self.rotation_knots)

    def translation_residual(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, 3) metres, like `rotation_residual`."""
        if self.basis is None:
            return self.translation[frames]
        return FREE_SCALE * self.translation[frames] + self.basis[frames] @ self.translation_knots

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
            rot[:, self.bone_idx] = axis_angle_to_matrix(self.rotation_residual(frames))
            pose = self.body.pose_from_rotations(rot, self.translation_residual(frames),
                                                 self.shape(), base)
            return pose, trans
        return matrix_to_axis_angle(self._local_rotations(frames)), \
            trans + self.translation_residual(frames)

    def _local_rotations(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, J, 3, 3) refined local rotations of `frames`, for axis-angle (SMPL-family)
        motions: each refined bone's residual composed on the left of its input rotation."""
        local = axis_angle_to_matrix(self.base_pose[frames]).clone()
        delta = axis_angle_to_matrix(self.rotation_residual(frames))    # (B, K, 3, 3)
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
        freedom the images do not see where the estimator put them. With a spline, the
        per-frame parts pay FREE_PRIOR times more on top.

        The mean square over frames is the square of the clip's mean plus the spread around
        it; the spread pays `frame_prior` times its share, so the two can be weighed apart:
        what all frames share (the root's depth along the camera ray, which one camera hardly
        tells from the body's size) is where the images say least (docs/reconstruction.md,
        "Motion prior", has what freeing the spread measured)."""
        every = torch.arange(self.frames, device=self.base_pose.device)
        rotation_mean, rotation_spread = _mean_and_spread(
            self.rotation_residual(every) / ROTATION_SIGMA)
        translation_mean, translation_spread = _mean_and_spread(
            self.translation_residual(every) / TRANSLATION_SIGMA)
        prior = rotation_mean + translation_mean \
            + self.frame_prior * (rotation_spread + translation_spread) \
            + ((self.shape_delta / SHAPE_SIGMA) ** 2).mean()
        if self.basis is not None:
            free = FREE_SCALE ** 2 * (((self.rotation / ROTATION_SIGMA) ** 2).mean()
                                      + ((self.translation / TRANSLATION_SIGMA) ** 2).mean())
            prior = prior + self.frame_prior * FREE_PRIOR * free
        return prior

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
            root = self.base_translation + self.translation_residual(frames)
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


def _mean_and_spread(values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The two parts of `(values ** 2).mean()` over frames (dim 0): the clip mean's square
    and the squared spread around it, each averaged over the other dims."""
    mean = values.mean(0)
    return (mean ** 2).mean(), ((values - mean) ** 2).mean()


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
