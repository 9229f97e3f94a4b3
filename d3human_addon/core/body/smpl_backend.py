"""SMPL and SMPL-X from a user-supplied model file (.npz, or .pkl via the restricted unpickler).

Our own LBS with shape and pose blend shapes (Rodrigues; pose feature = R - I of the non-root
joints), batched, float32. The files' own frame is Y up, facing +Z; with `z_up=True` (default)
every output is turned into the world frame (Z up, facing -Y, like anny) by `SMPL_TO_WORLD`,
applied after the translation, so motion.npz keeps SMPL's native parameters.

Canonical space (DESIGN.md §4): the zero pose with the hips turned out by `leg_spread_deg`
(5 degrees) so the legs do not touch; `forward` returns transforms from there.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from ..errors import InputError
from ..io.npz import MAX_NPZ_BYTES, read_npz
from .model import BodyModel, BodyOutput
from .motion import validate_motion
from .rotations import axis_angle_to_matrix, invert_rigid, rigid
from .safe_pickle import safe_load_pickle

SMPL_BONES = [
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hand", "right_hand"]
_FINGERS = [f"{finger}{k}" for finger in ("index", "middle", "pinky", "ring", "thumb")
            for k in (1, 2, 3)]
SMPLX_BONES = (SMPL_BONES[:22] + ["jaw", "left_eye_smplhf", "right_eye_smplhf"]
               + [f"left_{f}" for f in _FINGERS] + [f"right_{f}" for f in _FINGERS])
# Y up (SMPL) -> Z up (world): (x, y, z) -> (x, -z, y), a +90 degree turn about X.
SMPL_TO_WORLD = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_REQUIRED = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")
_SMPLX_POSE_KEYS = (("global_orient", 1), ("body_pose", 21), ("jaw_pose", 1), ("leye_pose", 1),
                    ("reye_pose", 1), ("left_hand_pose", 15), ("right_hand_pose", 15))


def resolve_model_file(kind: str, path: Path, gender: str = "neutral") -> Path:
    """A model file, or the `SMPL[X]_{GENDER}.npz|pkl` inside a folder (or its smpl[x]/)."""
    if path.is_file():
        return path.resolve()
    if path.is_dir():
        stem = f"{kind.upper()}_{str(gender).upper()}"
        for folder in (path, path / kind):
            for ext in (".npz", ".pkl"):
                if (folder / (stem + ext)).is_file():
                    return (folder / (stem + ext)).resolve()
        raise InputError(f"{path}: no {stem}.npz or {stem}.pkl in this folder or its {kind}/")
    raise InputError(f"{path}: {kind} model file not found")


def read_model_file(path: Path) -> dict[str, np.ndarray]:
    """The arrays of an SMPL-family file; J_regressor densified. InputError names the file."""
    if path.suffix.lower() == ".pkl":
        raw = safe_load_pickle(path)
        if not isinstance(raw, dict):
            raise InputError(f"{path}: expected a dict of arrays, got {type(raw).__name__}")
    else:
        raw = read_npz(path, what="model file")
    missing = [k for k in _REQUIRED if k not in raw]
    if missing:
        raise InputError(f"{path}: missing model keys {missing} (an SMPL/SMPL-X file has "
                         f"{list(_REQUIRED)})")
    out = {}
    for key in _REQUIRED + ("hands_meanl", "hands_meanr"):
        value = raw.get(key)
        if value is None:
            continue
        out[key] = _plain_array(value, key, path)
    return out


def _plain_array(value, key: str, path: Path) -> np.ndarray:
    """A numeric array from what a model file holds (scipy.sparse densified, size capped)."""
    if hasattr(value, "toarray"):
        dense_bytes = math.prod(value.shape) * value.dtype.itemsize
        if dense_bytes > MAX_NPZ_BYTES:
            raise InputError(f"{path}: {key!r} is a {value.shape} sparse matrix, too large "
                             "to densify")
        value = value.toarray()
    try:
        value = np.asarray(value)
    except (ValueError, TypeError, MemoryError) as exc:  # ragged or odd nested lists
        raise InputError(f"{path}: {key!r} is not an array ({exc})") from None
    if value.dtype.kind not in "fiub":
        raise InputError(f"{path}: {key!r} must be numeric, got {value.dtype}")
    if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
        raise InputError(f"{path}: {key!r} contains NaN or infinite values")
    return value


def _float32(data: dict[str, np.ndarray], key: str, src: str) -> np.ndarray:
    with np.errstate(over="ignore"):
        array = data[key].astype(np.float32)
    if not np.all(np.isfinite(array)):  # finite float64 beyond float32's range
        raise InputError(f"{src}: {key!r} has values too large for float32")
    return array


def _indices(data: dict[str, np.ndarray], key: str, src: str) -> np.ndarray:
    array = data[key]
    if array.dtype.kind == "f" and np.abs(array).max(initial=0) >= 2.0 ** 62:
        raise InputError(f"{src}: {key!r} must hold indices, got values beyond int64")
    return array.astype(np.int64)


class SMPLBody(BodyModel):
    """SMPL / SMPL-X with our LBS.

    Args:
        path: model file (.npz or .pkl).
        kind: "smpl" | "smplx" (decides the motion.npz keys and the shape/expression split).
        device: torch device.
        gender: recorded only (the file decides the body).
        num_betas: shape components used at most (default: every shape component).
        num_expression: SMPL-X expression components (default: 100 of 400, else half).
        leg_spread_deg: hip turn of the canonical pose, degrees.
        z_up: turn outputs into the Z-up world frame (see module docstring).
        flat_hand_mean: SMPL-X hand poses are absolute (True) or offsets from the file's
            mean hand pose (False, the smplx package's default).
    """

    def __init__(self, path: str | Path, kind: str = "smpl", device: str | torch.device = "cpu",
                 gender: str = "neutral", num_betas: int | None = None,
                 num_expression: int | None = None, leg_spread_deg: float = 5.0,
                 z_up: bool = True, flat_hand_mean: bool = True):
        if kind not in ("smpl", "smplx"):
            raise InputError(f"SMPL backend kind must be 'smpl' or 'smplx', got {kind!r}")
        self.name, self.path, self.gender = kind, Path(path), str(gender)
        self.device = torch.device(device)
        data = read_model_file(self.path)
        src = str(self.path)
        v_template = _float32(data, "v_template", src)
        n_verts = v_template.shape[0] if v_template.ndim == 2 else -1
        if v_template.shape != (n_verts, 3):
            raise InputError(f"{src}: 'v_template' must be (V, 3), got {v_template.shape}")
        kintree = _indices(data, "kintree_table", src)
        if kintree.ndim != 2 or kintree.shape[0] != 2 or kintree.shape[1] == 0:
            raise InputError(f"{src}: 'kintree_table' must be (2, J) with J >= 1, got "
                             f"{kintree.shape}")
        n_joints = kintree.shape[1]
        self.parents = self._parents(kintree, src).to(self.device)
        shapedirs = _float32(data, "shapedirs", src)
        if shapedirs.ndim != 3 or shapedirs.shape[:2] != (n_verts, 3):
            raise InputError(f"{src}: 'shapedirs' must be (V={n_verts}, 3, S), got {shapedirs.shape}")
        total = shapedirs.shape[2]
        if kind == "smplx":
            n_expr_total = 100 if total >= 400 else total // 2
        else:
            n_expr_total = 0
        shape_space = total - n_expr_total
        n_betas = shape_space if num_betas is None else min(int(num_betas), shape_space)
        n_expr = n_expr_total if num_expression is None else min(int(num_expression), n_expr_total)
        posedirs = _float32(data, "posedirs", src)
        if posedirs.ndim != 3 or posedirs.shape[:2] != (n_verts, 3) or \
                posedirs.shape[2] != 9 * (n_joints - 1):
            raise InputError(f"{src}: 'posedirs' must be (V={n_verts}, 3, {9 * (n_joints - 1)}), "
                             f"got {posedirs.shape}")
        regressor = _float32(data, "J_regressor", src)
        weights = _float32(data, "weights", src)
        faces = _indices(data, "f", src)
        for key, arr, want in (("J_regressor", regressor, (n_joints, n_verts)),
                               ("weights", weights, (n_verts, n_joints))):
            if arr.shape != want:
                raise InputError(f"{src}: {key!r} must be {want}, got {arr.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] == 0:
            raise InputError(f"{src}: 'f' must be (F, 3) with F >= 1, got {faces.shape}")
        if faces.min() < 0 or faces.max() >= n_verts:
            raise InputError(f"{src}: 'f' must hold vertex indices in [0, {n_verts})")

        t = lambda a: torch.as_tensor(a, device=self.device)  # noqa: E731
        self.v_template = t(v_template)
        self.shapedirs = t(shapedirs[:, :, :n_betas])
        self.exprdirs = t(shapedirs[:, :, shape_space:shape_space + n_expr])
        self.posedirs = t(posedirs.reshape(n_verts * 3, -1).T.copy())  # (9(J-1), 3V)
        self.J_regressor = t(regressor)
        self._weights = t(weights / weights.sum(1, keepdims=True).clip(1e-12))
        self.faces = t(faces)
        names = {24: SMPL_BONES, 55: SMPLX_BONES}.get(n_joints)
        self.bone_names = list(names) if names else [f"joint_{i:02d}" for i in range(n_joints)]
        self.hands_mean = None
        if kind == "smplx" and not flat_hand_mean and "hands_meanl" in data:
            hands = [_float32(data, k, src).reshape(-1) for k in ("hands_meanl", "hands_meanr")
                     if k in data]
            if [h.size for h in hands] != [45, 45]:
                raise InputError(f"{src}: 'hands_meanl' and 'hands_meanr' must hold 45 values "
                                 "each (15 joints, axis-angle)")
            self.hands_mean = t(np.concatenate(hands).reshape(30, 3))
        self.leg_spread = math.radians(float(leg_spread_deg))
        self.to_world = SMPL_TO_WORLD.to(self.device) if z_up else torch.eye(3, device=self.device)

    @staticmethod
    def _parents(kintree: np.ndarray, src: str) -> torch.Tensor:
        ids = kintree[1]
        column = {int(j): i for i, j in enumerate(ids)}
        parents = []
        for i, p in enumerate(kintree[0]):
            p = int(p)
            parents.append(-1 if i == 0 else column.get(p, -2))
        if parents[0] != -1 or any(not 0 <= p < c for c, p in enumerate(parents) if c):
            raise InputError(f"{src}: 'kintree_table' must list the root first and every "
                             "parent before its children")
        return torch.tensor(parents, dtype=torch.int64)

    # ---- shape ----------------------------------------------------------------------------
    def default_shape(self) -> torch.Tensor:
        return torch.zeros(self.shapedirs.shape[2], device=self.device)

    def _betas(self, shape: torch.Tensor | None) -> torch.Tensor:
        if shape is None:
            return self.default_shape()
        shape = torch.as_tensor(shape, dtype=torch.float32, device=self.device)
        if shape.dim() != 1 or shape.shape[0] > self.shapedirs.shape[2]:
            raise InputError(f"{self.path}: betas must be (S,) with S <= "
                             f"{self.shapedirs.shape[2]}, got {tuple(shape.shape)}")
        return shape

    def _shaped(self, shape, expression=None) -> torch.Tensor:
        betas = self._betas(shape)
        v = self.v_template + torch.einsum("vcs,s->vc", self.shapedirs[..., :betas.shape[0]], betas)
        v = v.unsqueeze(0)
        if expression is not None and expression.shape[-1] > 0:
            if expression.shape[-1] > self.exprdirs.shape[2]:
                raise InputError(f"{self.path}: expression has {expression.shape[-1]} "
                                 f"components, the model {self.exprdirs.shape[2]}")
            v = v + torch.einsum("vce,be->bvc", self.exprdirs[..., :expression.shape[-1]],
                                 expression.to(v))
        return v  # (1 or B, V, 3)

    # ---- pose -----------------------------------------------------------------------------
    def rest_pose(self, batch: int = 1, shape: torch.Tensor | None = None) -> torch.Tensor:
        pose = torch.zeros(batch, self.num_bones, 3, device=self.device)
        if "left_hip" in self.bone_names:  # native frame: +Z forward, so turn about Z
            pose[:, self.bone_names.index("left_hip"), 2] = self.leg_spread
            pose[:, self.bone_names.index("right_hip"), 2] = -self.leg_spread
        return pose

    def _chain(self, rotations: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
        """World bone poses G (B, J, 4, 4) from local rotations (B, J, 3, 3), rest joints (B, J, 3)."""
        parents = self.parents.tolist()
        offsets = joints - torch.cat([joints[:, :1] * 0, joints[:, parents[1:]]], dim=1)
        local = rigid(rotations, offsets)
        chain = [local[:, 0]]
        for c in range(1, len(parents)):
            chain.append(chain[parents[c]] @ local[:, c])
        return torch.stack(chain, dim=1)

    def _kinematics(self, shape, pose, expression=None):
        """Native frame: shaped verts (B|1, V, 3), rotations (B, J, 3, 3), skinning
        transforms A (B, J, 4, 4) from the zero pose, posed joints (B, J, 3)."""
        if pose.dim() == 2:
            pose = pose.reshape(pose.shape[0], -1, 3)
        if pose.dim() != 3 or pose.shape[1:] != (self.num_bones, 3):
            raise InputError(f"{self.path}: pose must be (B, {self.num_bones}, 3) or "
                             f"(B, {3 * self.num_bones}) axis-angle, got {tuple(pose.shape)}")
        v_shaped = self._shaped(shape, expression)
        joints = torch.einsum("jv,bvc->bjc", self.J_regressor, v_shaped)
        rot = axis_angle_to_matrix(pose.to(torch.float32))
        world = self._chain(rot, joints.expand(pose.shape[0], -1, -1))
        # A_j = G_j [I | -J_j]: maps rest (zero-pose) points to posed ones.
        moved = (world[..., :3, :3] @ joints[..., None]).squeeze(-1)
        skin_t = rigid(world[..., :3, :3], world[..., :3, 3] - moved)
        return v_shaped, rot, skin_t, world[..., :3, 3]

    def _lbs(self, shape, pose, expression=None):
        """Native-frame LBS: posed verts (B, V, 3), skinning transforms A (B, J, 4, 4),
        posed joints (B, J, 3)."""
        v_shaped, rot, skin_t, joints = self._kinematics(shape, pose, expression)
        batch = rot.shape[0]
        eye = torch.eye(3, device=rot.device, dtype=rot.dtype)
        feature = (rot[:, 1:] - eye).reshape(batch, -1)
        v_posed = v_shaped + (feature @ self.posedirs).reshape(batch, -1, 3)
        return self.skin(v_posed, self._weights, skin_t), skin_t, joints

    def _to_world4(self) -> torch.Tensor:
        return rigid(self.to_world, self.to_world.new_zeros(3))

    def canonical(self, shape: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        verts, _, joints = self._lbs(shape, self.rest_pose(1))
        return verts[0] @ self.to_world.T, joints[0] @ self.to_world.T

    def skinning_weights(self) -> torch.Tensor:
        return self._weights

    def forward(self, shape: torch.Tensor, pose: torch.Tensor,
                translation: torch.Tensor | None = None,
                expression: torch.Tensor | None = None) -> BodyOutput:
        """Pose SMPL / SMPL-X.

        Args:
            shape: (S,) float32 betas, S <= the model's shape components.
            pose: (B, J, 3) or (B, 3J) float32 axis-angle, radians, SMPL joint order
                (joint 0 = global orientation about the pelvis joint).
            translation: optional (B, 3) float32 metres (SMPL `trans` / SMPL-X `transl`),
                added before the turn into the world frame.
            expression: optional (B, E) float32 SMPL-X expression coefficients.
        Returns:
            BodyOutput, world frame; bone_transforms map canonical points (leg-spread pose,
            world frame) to posed ones. Pose blend shapes are in `verts` but not in
            `bone_transforms` (`skin(canonical, weights, T)` differs by those correctives).
        """
        verts, skin_t, joints = self._lbs(shape, pose, expression)
        _, _, canon_t, _ = self._kinematics(shape, self.rest_pose(1))
        transforms = skin_t @ invert_rigid(canon_t)
        if translation is not None:
            translation = torch.as_tensor(translation, dtype=verts.dtype,
                                          device=verts.device).reshape(-1, 1, 3)
            verts, joints = verts + translation, joints + translation
            offset = torch.zeros_like(transforms[:, :1])
            offset[..., :3, 3] = translation
            transforms = transforms + offset
        c4 = self._to_world4()
        transforms = c4 @ transforms @ c4.transpose(-1, -2)
        return BodyOutput(verts=verts @ self.to_world.T, bone_transforms=transforms,
                          joints=joints @ self.to_world.T)

    # ---- motion.npz -----------------------------------------------------------------------
    def check_motion(self, motion: Mapping[str, np.ndarray], source: str = "motion.npz") -> None:
        validate_motion(motion, source)
        if str(motion["body_model"]) != self.name:
            raise InputError(f"{source}: body_model is {str(motion['body_model'])!r}, "
                             f"this is the {self.name} body model ({self.path})")
        want = 24 if self.name == "smpl" else 55
        if self.num_bones != want:
            raise InputError(f"{self.path}: a {self.name} model has {want} joints, this file "
                             f"has {self.num_bones}")
        if np.asarray(motion["betas"]).shape[0] > self.shapedirs.shape[2]:
            raise InputError(f"{source}: {len(motion['betas'])} betas, the model "
                             f"{self.path.name} has {self.shapedirs.shape[2]}")

    def params_from_motion(self, motion: Mapping[str, np.ndarray],
                           source: str = "motion.npz") -> dict[str, torch.Tensor]:
        self.check_motion(motion, source)
        t = lambda k: torch.as_tensor(np.asarray(motion[k], dtype=np.float32),  # noqa: E731
                                      device=self.device)
        params = {"shape": t("betas")}
        if self.name == "smpl":
            params["pose"] = t("poses").reshape(-1, 24, 3)
            params["translation"] = t("trans")
            return params
        frames = motion["global_orient"].shape[0]
        parts = []
        for key, joints in _SMPLX_POSE_KEYS:
            parts.append(t(key).reshape(frames, joints, 3) if key in motion else
                         torch.zeros(frames, joints, 3, device=self.device))
        pose = torch.cat(parts, dim=1)
        if self.hands_mean is not None:
            pose = torch.cat([pose[:, :25], pose[:, 25:] + self.hands_mean], dim=1)
        params["pose"] = pose
        params["translation"] = t("transl")
        if "expression" in motion:
            params["expression"] = t("expression")
        return params
