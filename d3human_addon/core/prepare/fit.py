"""Fitting anny to one video: shape, per-frame pose and root translation.

Terms (all frames at once, Adam):
- 2D: landmark reprojection, Cauchy loss on the error over the person's height, weighted
  by MediaPipe's visibility;
- 3D: directions between landmarks against MediaPipe's world landmarks (camera axes),
  which carry the depth order 2D alone cannot tell;
- silhouette (`fit_silhouette`): the rendered body must stay inside the person mask and
  cover the pixels parsed as skin (and, weakly, clothing: garments may be loose);
- priors: per-joint angle scales, elbows and knees as hinges that do not over-extend,
  a small body tilt (the camera is level), the phenotype near an average adult; and
  temporal smoothness (velocity and acceleration of every angle and of the translation).
Parameterization: per frame the root turns by Rz(yaw) @ exp(tilt) and moves by t; the
other active bones turn by exp(theta) (axis-angle, anny's `pose_from_rotations` axes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..body.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from . import fit_init
from . import landmarks as LM
from .body_render import render_silhouettes
from .progress import Progress
from .rig import FitRig, ShapeBasis
from .settings import FitSettings

ACTIVE_BONES = ("root", "spine05", "spine03", "spine01", "neck01", "head",
                "clavicle.L", "upperarm01.L", "lowerarm01.L", "wrist.L",
                "clavicle.R", "upperarm01.R", "lowerarm01.R", "wrist.R",
                "upperleg01.L", "lowerleg01.L", "foot.L",
                "upperleg01.R", "lowerleg01.R", "foot.R")
# Angle scale (radians, one standard deviation) of each non-root active bone's prior.
PRIOR_SIGMA = {"spine05": 0.2, "spine03": 0.2, "spine01": 0.2, "neck01": 0.3, "head": 0.4,
               "clavicle": 0.12, "upperarm01": 0.7, "lowerarm01": 0.8, "wrist": 0.5,
               "upperleg01": 0.5, "lowerleg01": 0.6, "foot": 0.35}
# Hinges: world axis at rest about which positive angles flex (forearm forward, shin back).
HINGES = {"lowerarm01.L": (-1.0, 0.0, 0.0), "lowerarm01.R": (-1.0, 0.0, 0.0),
          "lowerleg01.L": (1.0, 0.0, 0.0), "lowerleg01.R": (1.0, 0.0, 0.0)}
MAX_FLEXION = 2.6
FOOT_LANDMARKS = [LM.index(f"{s}_{p}") for s in ("left", "right") for p in ("heel", "foot_index")]
GROUND_SOFTNESS = 0.02    # metres: soft minimum over the foot points
GROUND_SCALE_CM = 2.0     # ground spread where its penalty turns from quadratic to linear
SMOOTH_SCALE_RAD = 0.15   # change per frame (rad) where smoothing turns linear
SMOOTH_SCALE_M = 0.03     # ... and for the translation (metres)
CLOTH_COVER = 0.3         # weight of clothing pixels the body does not cover (loose garments)
LIMB_LANDMARKS = tuple(LM.index(f"{s}_{p}") for s in ("left", "right")
                       for p in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"))


@dataclass
class FitInputs:
    """What the fit sees of N frames (all numpy).

    landmarks: (N, L, 2) float32 pixels; confidence: (N, L) float32 in [0, 1];
    world: (N, L, 3) float32 metres in camera axes (MediaPipe world landmarks);
    person_height: (N,) float32 pixels; valid: (N,) bool frames with a detection;
    K: (3, 3), world_to_camera: (4, 4) float64; fps: frames per second.
    """

    landmarks: np.ndarray
    confidence: np.ndarray
    world: np.ndarray
    person_height: np.ndarray
    valid: np.ndarray
    K: np.ndarray
    world_to_camera: np.ndarray
    fps: float


@dataclass
class BodyFit:
    """The fitted body. phenotype (6,); rotations (N, A, 3, 3) of FitRig's active bones;
    translation (N, 3) metres (root head displacement); all float32 tensors."""

    phenotype: torch.Tensor
    rotations: torch.Tensor
    translation: torch.Tensor


class BodyFitter:
    """Holds the parameters and runs the fit stages (see module docstring)."""

    def __init__(self, body, inputs: FitInputs, settings: FitSettings | None = None,
                 progress: Progress | None = None, rig: FitRig | None = None):
        self.body = body
        self.rig = rig or FitRig(body, ACTIVE_BONES)
        self.inputs = inputs
        self.settings = settings or FitSettings()
        self.progress = progress or Progress()
        self.basis = ShapeBasis.linearize(body, body.default_shape().cpu())
        n = len(inputs.landmarks)
        f = torch.float32
        self.uv = torch.as_tensor(inputs.landmarks, dtype=f)
        conf = inputs.confidence * inputs.valid[:, None]
        self.w2d = torch.as_tensor(conf * LM.WEIGHTS_2D[None], dtype=f)
        # Feet count for the ground only when they are seen, inside the image.
        feet = inputs.landmarks[:, FOOT_LANDMARKS]
        width, height = 2 * inputs.K[0, 2] + 1, 2 * inputs.K[1, 2] + 1
        inside = ((feet[..., 0] > 0) & (feet[..., 0] < width - 1) & (feet[..., 1] > 0)
                  & (feet[..., 1] < height - 1)).all(axis=1)
        self.foot_weight = torch.as_tensor(conf[:, FOOT_LANDMARKS].min(axis=1) * inside,
                                           dtype=f)
        self.height = torch.as_tensor(np.maximum(inputs.person_height, 8.0), dtype=f)
        self.R_wc = torch.as_tensor(inputs.world_to_camera[:3, :3], dtype=f)
        self.t_wc = torch.as_tensor(inputs.world_to_camera[:3, 3], dtype=f)
        self.K = torch.as_tensor(inputs.K, dtype=f)
        dirs = torch.as_tensor(LM.DIRECTIONS, dtype=f)
        self.dir_matrix = dirs
        target = torch.einsum("pl,nld->npd", dirs, torch.as_tensor(inputs.world, dtype=f))
        self.dir_target = target / target.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        used = (dirs != 0).float()                                      # (P, L)
        c = torch.as_tensor(conf, dtype=f)
        big = torch.where(used[None] > 0, c[:, None, :], torch.ones_like(c[:, None, :]))
        self.w3d = big.min(dim=-1).values                               # (N, P)
        names = self.rig.bone_names
        active = [names[int(b)] for b in self.rig.active_index[1:]]
        self.sigma = torch.tensor([PRIOR_SIGMA.get(a, PRIOR_SIGMA.get(a.split(".")[0], 0.5))
                                   for a in active], dtype=f)
        self.hinge_slot = torch.tensor([k for k, a in enumerate(active) if a in HINGES])
        self.hinge_axis = torch.tensor([HINGES[a] for a in active if a in HINGES], dtype=f)
        self.smooth_scale = float(np.clip(inputs.fps / 30.0, 0.25, 2.0)) ** 2
        self._init_parameters(n)

    # ------------------------------------------------------------------ parameters
    def _init_parameters(self, n: int) -> None:
        inp = self.inputs
        c2w = inp.world_to_camera[:3, :3].T
        rot = fit_init.body_frames(inp.world.astype(np.float64), c2w)
        rot = fit_init.fill_missing(rot, inp.valid)
        yaw, tilt = fit_init.yaw_tilt(rot)
        hips = fit_init.hip_positions(inp.landmarks, inp.confidence, inp.world, inp.K,
                                      inp.world_to_camera)
        hips = fit_init.fill_missing(hips, inp.valid)
        with torch.no_grad():
            verts, heads = self.basis.rest(self.basis.phenotype0)
            rest_lm = self.rig.landmarks(
                self._transforms_from(torch.eye(3)[None].expand(1, self.rig.num_active, 3, 3),
                                      torch.zeros(1, 3), heads), verts)[0]
        hip_rest = 0.5 * (rest_lm[LM.index("left_hip")] + rest_lm[LM.index("right_hip")])
        head0 = heads[0].double().numpy()
        R = torch.as_tensor(rot)
        # root head ends at R (h0 - h0) + h0 + t; the hips at R (hip_rest - h0) + h0 + t.
        offset = torch.einsum("nij,j->ni", R, torch.as_tensor(hip_rest.double().numpy() - head0))
        trans = torch.as_tensor(hips) - offset - torch.as_tensor(head0)
        f = torch.float32
        self.yaw = torch.nn.Parameter(torch.as_tensor(yaw, dtype=f))
        self.tilt = torch.nn.Parameter(matrix_to_axis_angle(torch.as_tensor(tilt, dtype=f)))
        self.trans = torch.nn.Parameter(trans.to(f))
        self.theta = torch.nn.Parameter(torch.zeros(n, self.rig.num_active - 1, 3))
        self.phen_logit = torch.nn.Parameter(torch.zeros(6))
        with torch.no_grad():
            depth = (hips @ inp.world_to_camera[:3, :3].T + inp.world_to_camera[:3, 3])[:, 2]
            init = self._limb_init(rot, rest_lm.double().numpy(), np.maximum(depth, 0.3))
            self.theta[:] = torch.as_tensor(init, dtype=f)

    def _limb_init(self, root: np.ndarray, rest_lm: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Axis-angles (N, A-1, 3) turning arms and legs onto the lifted limb directions."""
        inp = self.inputs
        names = [self.rig.bone_names[int(b)] for b in self.rig.active_index[1:]]
        theta = np.zeros((len(root), len(names), 3))
        c2w = inp.world_to_camera[:3, :3].T
        for side, s_ in (("left", "L"), ("right", "R")):
            for upper, lower, (a, b, c) in (
                    (f"upperarm01.{s_}", f"lowerarm01.{s_}", ("shoulder", "elbow", "wrist")),
                    (f"upperleg01.{s_}", f"lowerleg01.{s_}", ("hip", "knee", "ankle"))):
                ia, ib, ic = (LM.index(f"{side}_{x}") for x in (a, b, c))
                rest1, rest2 = rest_lm[ib] - rest_lm[ia], rest_lm[ic] - rest_lm[ib]
                dirs = fit_init.lift_directions(
                    inp.landmarks.astype(np.float64), inp.world.astype(np.float64), depth,
                    inp.K, [(ia, ib), (ib, ic)],
                    np.array([np.linalg.norm(rest1), np.linalg.norm(rest2)])) @ c2w.T
                n = len(root)
                local1 = np.einsum("nji,nj->ni", root, dirs[:, 0])       # root^T t
                r1 = fit_init.minimal_rotation(np.tile(rest1, (n, 1)), local1)
                parent2 = root @ r1
                local2 = np.einsum("nji,nj->ni", parent2, dirs[:, 1])
                axis = np.array(HINGES[lower])
                angle = np.clip(fit_init.hinge_angle(np.tile(rest2, (n, 1)), local2, axis),
                                0.0, MAX_FLEXION)
                theta[:, names.index(upper)] = matrix_to_axis_angle(
                    torch.as_tensor(r1, dtype=torch.float64)).numpy()
                theta[:, names.index(lower)] = axis * angle[:, None]
        return fit_init.fill_missing(theta, inp.valid)

    def phenotype(self) -> torch.Tensor:
        return torch.sigmoid(self.phen_logit) * 0.98 + 0.01

    def root_rotation(self, idx=slice(None)) -> torch.Tensor:
        yaw = self.yaw[idx]
        c, s = torch.cos(yaw), torch.sin(yaw)
        z, o = torch.zeros_like(yaw), torch.ones_like(yaw)
        rz = torch.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(-1, 3, 3)
        return rz @ axis_angle_to_matrix(self.tilt[idx])

    def rotations(self, idx=slice(None)) -> torch.Tensor:
        """(B, A, 3, 3) active rotations, root first."""
        return torch.cat([self.root_rotation(idx)[:, None],
                          axis_angle_to_matrix(self.theta[idx])], dim=1)

    def _transforms_from(self, rotations, translation, heads):
        return self.rig.kinematics(rotations, translation, heads)

    def posed(self, idx=slice(None)):
        """(transforms (B, A, 3, 4), rest verts (V, 3), heads (J, 3)) of frames idx."""
        verts, heads = self.basis.rest(self.phenotype())
        return self._transforms_from(self.rotations(idx), self.trans[idx], heads), verts, heads

    def project(self, points: torch.Tensor) -> torch.Tensor:
        """World points (B, P, 3) -> pixels (B, P, 2)."""
        cam = points @ self.R_wc.T + self.t_wc
        z = cam[..., 2:3].clamp_min(0.05)
        uvw = cam @ self.K.T
        return uvw[..., :2] / z

    # ------------------------------------------------------------------ losses
    def keypoint_losses(self, only_torso: bool = False) -> dict[str, torch.Tensor]:
        s = self.settings
        T, verts, _ = self.posed()
        lm = self.rig.landmarks(T, verts)                                  # (N, L, 3)
        err = (self.project(lm) - self.uv).norm(dim=-1) / (self.height[:, None] * s.sigma_2d)
        w = self.w2d
        if only_torso:
            torso = torch.zeros(w.shape[1])
            torso[[LM.index(n) for n in ("left_shoulder", "right_shoulder", "left_hip",
                                         "right_hip")]] = 1.0
            w = w * torso
        loss2d = (w * torch.log1p(err ** 2)).sum() / w.sum().clamp_min(1e-6)
        d = torch.einsum("pl,nld->npd", self.dir_matrix, lm) @ self.R_wc.T
        d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        cos = (d * self.dir_target).sum(-1)
        w3 = self.w3d
        loss3d = (w3 * (1.0 - cos)).sum() / w3.sum().clamp_min(1e-6)
        out = {"2d": s.w_2d * loss2d, "3d": s.w_3d * loss3d}
        if not only_torso and len(lm) >= 2:
            out["ground"] = s.w_ground * self.ground_loss(lm)
        out.update(self.prior_losses())
        return out

    def ground_loss(self, lm: torch.Tensor) -> torch.Tensor:
        """Spread over frames of the lowest foot point's height along the mean body up.

        The camera is static, so the floor is one plane in the world: the foot on the
        ground stays at one height (walking, turning, dancing; not jumping). Frames count
        by how well their feet are seen. Units: cm^2.
        """
        w = self.foot_weight
        if float(w.sum()) <= 0:
            return lm.new_zeros(())
        up = (self.root_rotation()[:, :, 2] * w[:, None]).sum(0)
        up = (up / up.norm()).detach()
        height = lm[:, FOOT_LANDMARKS] @ up                                  # (N, 4) m
        lowest = -GROUND_SOFTNESS * torch.logsumexp(-height / GROUND_SOFTNESS, dim=1)
        mean = (w * lowest).sum() / w.sum()
        # Charbonnier in cm: a frame whose feet disagree by decimetres (a jump, a bad
        # detection) pulls linearly, not quadratically, against the robust 2D term.
        d = (lowest - mean) * 100.0
        return (w * GROUND_SCALE_CM ** 2 * (torch.sqrt(1 + (d / GROUND_SCALE_CM) ** 2) - 1)
                ).sum() / w.sum()

    def prior_losses(self) -> dict[str, torch.Tensor]:
        s = self.settings
        theta = self.theta
        pose = ((theta / self.sigma[None, :, None]) ** 2).sum(-1).mean(0).sum()
        hinge = theta[:, self.hinge_slot]                                # (N, H, 3)
        along = (hinge * self.hinge_axis).sum(-1)
        off = hinge - along[..., None] * self.hinge_axis
        hinge_loss = ((off ** 2).sum(-1) + torch.relu(-along) ** 2
                      + torch.relu(along - MAX_FLEXION) ** 2).mean(0).sum()
        out = {"pose": s.w_pose_prior * 0.01 * pose, "hinge": s.w_hinge * 0.01 * hinge_loss,
               "tilt": s.w_tilt * 0.01 * (self.tilt ** 2).sum(-1).mean(),
               "shape": s.w_shape * 0.01 * ((self.phenotype() - 0.5) ** 2).sum()}
        if len(theta) >= 3:
            k = self.smooth_scale

            def vel_acc(x, scale):
                # Charbonnier: quadratic for small changes, linear beyond `scale`, so a
                # sudden start (or a fast turn) is not forbidden, only smoothed.
                def robust(d):
                    return (scale ** 2 * (torch.sqrt(1 + (d / scale) ** 2) - 1)).flatten(1)
                return (robust(x[1:] - x[:-1]).sum(-1).mean(),
                        robust(x[2:] - 2 * x[1:-1] + x[:-2]).sum(-1).mean())

            jv, ja = vel_acc(theta, SMOOTH_SCALE_RAD)
            _, ra = vel_acc(torch.cat([self.tilt, self.yaw[:, None]], dim=1), SMOOTH_SCALE_RAD)
            _, ta = vel_acc(self.trans, SMOOTH_SCALE_M)
            # Accelerations, not velocities, for the root: a steady turn or walk costs nothing.
            out["smooth"] = (k * s.w_velocity * 0.01 * jv + s.w_acceleration * 0.01 * ja
                             + s.w_root_acceleration * ra + s.w_translation_smooth * ta)
        return out

    # ------------------------------------------------------------------ stages
    def _optimize(self, params, steps: int, stage: str, losses_fn, lr: float,
                  report_as: str = "fit") -> dict:
        if steps == 0:
            return {}
        opt = torch.optim.Adam(params, lr=lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps, eta_min=lr * 0.1)
        last = {}
        for step in range(steps):
            self.progress.step(report_as, step, steps, stage)
            opt.zero_grad(set_to_none=True)
            terms = losses_fn(step)
            total = sum(terms.values())
            total.backward()
            opt.step()
            sched.step()
            last = {k: float(v.detach()) for k, v in terms.items()}
        return last

    def fit_keypoints(self) -> dict:
        """Global stage (root only, torso landmarks), then every joint and the shape."""
        s = self.settings
        self._optimize([self.yaw, self.tilt, self.trans], s.global_steps, "global",
                       lambda _: self.keypoint_losses(only_torso=True), s.learning_rate)
        last = self._optimize([self.yaw, self.tilt, self.trans, self.theta, self.phen_logit],
                              s.pose_steps, "pose", lambda _: self.keypoint_losses(),
                              s.learning_rate)
        self.relinearize()
        return last

    def fit_silhouette(self, view, person: np.ndarray, skin: np.ndarray,
                       cloth: np.ndarray) -> dict:
        """Add the silhouette term (frames in batches) to the keypoint terms.

        Args:
            view: CropView of the frames; person, skin, cloth: (N, h, w) float32 in [0, 1],
                the person mask and its parsed body / clothing parts at crop resolution.
        The body must stay inside the person, cover the skin, and (weakly) the clothing.
        """
        s = self.settings
        n = len(person)
        if s.silhouette_steps == 0 or n == 0:
            return {}
        person_t, skin_t, cloth_t = (torch.as_tensor(a, dtype=torch.float32)
                                     for a in (person, skin, cloth))
        area = person_t.sum((1, 2)).clamp_min(1.0)
        rng = np.random.default_rng(0)
        order: list[int] = []

        def batch() -> np.ndarray:
            nonlocal order
            if len(order) < min(s.silhouette_batch, n):
                order = order + list(rng.permutation(n))
            picked, order = order[:min(s.silhouette_batch, n)], order[min(s.silhouette_batch, n):]
            return np.sort(np.array(picked))

        def losses(_step):
            idx = batch()
            terms = self.keypoint_losses()
            T, rest, _ = self.posed(torch.as_tensor(idx))
            verts = self.rig.verts(T, rest)
            camera = view.camera(self.inputs.K, self.inputs.world_to_camera, idx)
            sil = render_silhouettes(camera, verts, self.rig.faces)
            i = torch.as_tensor(idx)
            outside = (sil * (1 - person_t[i])).sum((1, 2))
            uncovered_skin = (skin_t[i] * (1 - sil)).sum((1, 2))
            uncovered_cloth = (cloth_t[i] * (1 - sil)).sum((1, 2))
            per_frame = (outside + uncovered_skin + CLOTH_COVER * uncovered_cloth) / area[i]
            terms["silhouette"] = s.w_silhouette * per_frame.mean()
            return terms

        params = [self.yaw, self.tilt, self.trans, self.theta, self.phen_logit]
        last = self._optimize(params, s.silhouette_steps, "silhouette", losses,
                              s.learning_rate * 0.5, report_as="refine")
        self.relinearize()
        return last

    def relinearize(self) -> None:
        """Re-centre the shape basis on the current phenotype (exact there)."""
        with torch.no_grad():
            self.basis = ShapeBasis.linearize(self.body, self.phenotype().detach())

    def result(self) -> BodyFit:
        with torch.no_grad():
            return BodyFit(self.phenotype().detach().clone(), self.rotations().detach().clone(),
                           self.trans.detach().clone())


def limb_confidence(confidence: np.ndarray) -> np.ndarray:
    """(N, L) -> (N,) mean confidence of the 12 limb landmarks."""
    return confidence[:, list(LIMB_LANDMARKS)].mean(axis=1)
