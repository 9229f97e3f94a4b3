"""A fast, differentiable view of the anny body for fitting: kinematics, landmarks, shape.

`AnnyBody.forward` rebuilds anny's rest model (phenotype blendshapes, ~0.2 s) on every call.
The fit evaluates the body thousands of times, so this module
- linearizes the rest surface and skeleton in the phenotype around a working point
  (finite differences, re-linearized between fit stages; anny's blendshapes are piecewise
  linear, so the model is exact within a cell), and
- poses it with its own forward kinematics, which follow `AnnyBody.pose_from_rotations`'s
  convention exactly: bone c turns by R_c about its rest head h_c, in world axes carried by
  its parent: D_c(x) = D_parent(R_c (x - h_c) + h_c), D_root(x) = R_0 (x - h_0) + h_0 + t.
  (tests/core/prepare/test_rig.py checks it against `AnnyBody.forward`.)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..body.lbs import linear_blend_skinning
from .landmarks import landmark_regressor

PHENOTYPE_STEP = 0.05


@dataclass
class ShapeBasis:
    """Rest surface and joints as an affine function of the phenotype near `phenotype0`.

    verts0: (V, 3), heads0: (J, 3) float32 metres, canonical space, at phenotype0 (6,);
    dverts: (6, V, 3), dheads: (6, J, 3) float32, derivatives per unit of phenotype.
    """

    phenotype0: torch.Tensor
    verts0: torch.Tensor
    heads0: torch.Tensor
    dverts: torch.Tensor
    dheads: torch.Tensor

    @classmethod
    def linearize(cls, body, phenotype: torch.Tensor) -> "ShapeBasis":
        """Finite-difference the rest model of `body` (an AnnyBody) around `phenotype`."""
        phen = torch.as_tensor(phenotype, dtype=torch.float32).clamp(0.0, 1.0)
        with torch.no_grad():
            v0, h0 = body.canonical(phen)
            dv, dh = [], []
            for i in range(phen.numel()):
                # One-sided step away from the nearer bound keeps the probe inside [0, 1].
                step = PHENOTYPE_STEP if phen[i] <= 0.5 else -PHENOTYPE_STEP
                probe = phen.clone()
                probe[i] += step
                v, h = body.canonical(probe)
                dv.append((v - v0) / step)
                dh.append((h - h0) / step)
        return cls(phen, v0, h0, torch.stack(dv), torch.stack(dh))

    def rest(self, phenotype: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(verts (V, 3), heads (J, 3)) at `phenotype` (6,), differentiable."""
        delta = phenotype - self.phenotype0
        return (self.verts0 + torch.einsum("s,svd->vd", delta, self.dverts),
                self.heads0 + torch.einsum("s,sjd->jd", delta, self.dheads))


class FitRig:
    """anny's skeleton reduced to the bones the fit turns, with skinning and landmarks.

    A bone that does not turn moves exactly like its parent (D_c = D_parent when R_c = I),
    so the fit's kinematics run over the `active` bones only (root first) and every other
    bone's skinning weight is added to its nearest active ancestor.

    Args:
        body: the AnnyBody (from `load_body_model("anny")`).
        active: names of the bones the fit turns, the root first, parents before children.
    Attributes:
        active_index: (A,) int64 anny bone index of each active bone;
        active_parent: (A,) int64 index into `active` of the nearest active ancestor (-1 root);
        bone_to_active: (J,) int64 active bone every anny bone moves with;
        weights: (V, A) float32 skinning weights merged onto the active bones;
        faces: (F, 3) int64 outer skin triangles (eyes and teeth left out).
    """

    def __init__(self, body, active: tuple[str, ...]):
        self.body = body
        self.bone_names = list(body.bone_names)
        if active[0] != self.bone_names[0]:
            raise ValueError("the first active bone must be the root")
        parents = body.parents.cpu().tolist()
        self.active_index = torch.tensor([self.bone_names.index(n) for n in active])
        position = {int(b): i for i, b in enumerate(self.active_index)}
        bone_to_active = []
        for c in range(len(parents)):
            a = c
            while a not in position:
                a = parents[a]
            bone_to_active.append(position[a])
        self.bone_to_active = torch.tensor(bone_to_active)
        self.active_parent = torch.tensor(
            [-1] + [int(self.bone_to_active[parents[int(b)]]) for b in self.active_index[1:]])
        if any(int(p) >= i for i, p in enumerate(self.active_parent)):
            raise ValueError("active bones must list parents before children")
        merge = torch.zeros(len(parents), len(active))
        merge[torch.arange(len(parents)), self.bone_to_active] = 1.0
        self.weights = body.skinning_weights().cpu().float() @ merge
        self.faces = body.shell_faces().cpu()
        dense = landmark_regressor(body)                       # (L, V)
        self.landmark_vertices = torch.nonzero(dense.abs().sum(0) > 0).flatten()
        # m[l, a] = sum_p r_lp w_pa: the landmark's skinning weight on each active bone.
        reg = dense[:, self.landmark_vertices]
        self._landmark_reg = reg
        self._landmark_mass = reg @ self.weights[self.landmark_vertices]

    @property
    def num_active(self) -> int:
        return len(self.active_index)

    def kinematics(self, rotations: torch.Tensor, translation: torch.Tensor,
                   heads: torch.Tensor) -> torch.Tensor:
        """World transforms D_a (canonical point -> posed world point) of the active bones.

        Args:
            rotations: (B, A, 3, 3) float32, each active bone's turn about its head (the
                convention of `AnnyBody.pose_from_rotations`; index 0 is the root).
            translation: (B, 3) float32 metres, world displacement of the root head.
            heads: (J, 3) float32 metres, rest bone heads of all anny bones (canonical).
        Returns:
            (B, A, 3, 4) float32 rigid transforms [M | b], x_posed = M x + b.
        """
        h = heads[self.active_index]                                     # (A, 3)
        local_t = h[None] - torch.einsum("barc,ac->bar", rotations, h)   # h - R h
        # unbind (not indexing) so that the backward pass stacks instead of scattering.
        rots, lts = rotations.unbind(1), local_t.unbind(1)
        mats = [rots[0]]
        offs = [lts[0] + translation]
        for a in range(1, self.num_active):
            p = int(self.active_parent[a])
            mats.append(mats[p] @ rots[a])
            offs.append((mats[p] @ lts[a][..., None])[..., 0] + offs[p])
        return torch.cat([torch.stack(mats, 1), torch.stack(offs, 1)[..., None]], dim=-1)

    def landmarks(self, transforms: torch.Tensor, rest_verts: torch.Tensor) -> torch.Tensor:
        """Posed landmark points (B, L, 3), world metres.

        Linear in the transforms: sum_a M_a X_la + b_a m_la with X_la = sum_p r_lp w_pa x_p.
        """
        pts = rest_verts[self.landmark_vertices]                             # (P, 3)
        X = torch.einsum("lp,pa,pc->lac", self._landmark_reg,
                         self.weights[self.landmark_vertices], pts)           # (L, A, 3)
        return (torch.einsum("barc,lac->blr", transforms[..., :3], X)
                + torch.einsum("bar,la->blr", transforms[..., 3], self._landmark_mass))

    def joints(self, transforms: torch.Tensor, heads: torch.Tensor,
               bones: torch.Tensor) -> torch.Tensor:
        """Posed heads (B, K, 3) of anny bones `bones` (K,) int64: D_{active(c)}(h_c)."""
        D = transforms[:, self.bone_to_active[bones]]
        return torch.einsum("bkrc,kc->bkr", D[..., :3], heads[bones]) + D[..., 3]

    def verts(self, transforms: torch.Tensor, rest_verts: torch.Tensor) -> torch.Tensor:
        """All posed vertices (B, V, 3): LBS of rest_verts (V, 3) over the active bones'
        (B, A, 3, 4) transforms."""
        return linear_blend_skinning(rest_verts, self.weights, transforms)

    def full_rotations(self, rotations: torch.Tensor) -> torch.Tensor:
        """(B, A, 3, 3) active rotations -> (B, J, 3, 3) for `AnnyBody.pose_from_rotations`."""
        B = rotations.shape[0]
        eye = torch.eye(3, dtype=rotations.dtype).expand(B, len(self.bone_names), 3, 3)
        return eye.index_copy(1, self.active_index, rotations)
