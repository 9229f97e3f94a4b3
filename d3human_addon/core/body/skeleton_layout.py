"""Where the parts of a body skeleton are: found from its hierarchy and rest joints.

Canonical space (docs/conventions.md): Z up, metres, the person's left on +X. From the root
the *up chain* climbs the body's midline: at each bone it goes on through the child whose
bones reach highest, as long as they lie on the midline (their mean X within a quarter of
the most lateral sibling's), and it ends at the head, where they do not (anny's and
SMPL-X's eyes are a left/right pair above the jaw; SMPL's head is a leaf). The lateral subtrees
leaving the up chain are limbs: per side the one reaching lowest is the leg, the one
reaching farthest out among the others the arm; the hips are where the legs leave, the
chest where the arms do. A limb runs from the body as a chain of single children and ends
where it fans out into several (fingers, toes) or at a leaf: that end is the hand or foot.

Within a limb the shoulder, elbow, hip and knee come from the body model's names where they
are known (`core.body.retarget`'s name table and name guessing: anny, SMPL, CMU-like
names), else from the chain itself (the elbow or knee is the chain joint nearest the middle
of the limb). The hand's children are fingers, told apart by position: the thumb's tip lies
farthest from every other tip; index, middle, ring and pinky follow it side by side.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..geometry.polyline import arc_lengths

SIDES = ("Left", "Right")
FINGER_NAMES = ("Thumb", "Index", "Middle", "Ring", "Pinky")
# `SkeletonLayout.bone_groups` values: the body, below a hand, below the head.
BONE_GROUPS = ("Body", "Fingers", "Face")


@dataclass(frozen=True)
class Arm:
    """Bone indices of one arm, each tuple in chain order from the body outward.

    clavicle: from the chest to the upper arm (may be empty).  upper: the upper arm, its
    first bone starting at the shoulder joint (the others are twist bones).  lower: the
    forearm likewise, from the elbow.  hand: the wrist bone.  fingers: FINGER_NAMES entry
    -> the chain from the hand outward (a metacarpal first where there is one); empty when
    the hand has fewer than three fingers.
    """

    clavicle: tuple[int, ...]
    upper: tuple[int, ...]
    lower: tuple[int, ...]
    hand: int
    fingers: dict[str, tuple[int, ...]]


@dataclass(frozen=True)
class Leg:
    """Bone indices of one leg: hip (from the hips to the thigh, may be empty), upper (the
    thigh, from the hip joint), lower (the shin, from the knee), foot (the ankle bone),
    toes (the one toe chain of a foot that has a single one, e.g. SMPL's; else empty)."""

    hip: tuple[int, ...]
    upper: tuple[int, ...]
    lower: tuple[int, ...]
    foot: int
    toes: tuple[int, ...]


@dataclass(frozen=True)
class SkeletonLayout:
    """The parts of a skeleton of J bones (indices into its bone list).

    up: the up chain, root first, head last.  hips: the up-chain bone the legs leave from
    (the root for anny and SMPL).  spine: the up-chain bones after the hips up to the chest
    (where the arms leave), inclusive.  neck: those between the chest and the head.
    arms, legs: SIDES entry -> `Arm` / `Leg`.
    children: each bone's children, in bone order.  subtrees: each bone followed by every
    bone below it, parents before children.
    """

    parents: tuple[int, ...]
    up: tuple[int, ...]
    hips: int
    spine: tuple[int, ...]
    neck: tuple[int, ...]
    head: int
    arms: dict[str, Arm]
    legs: dict[str, Leg]
    children: tuple[tuple[int, ...], ...] = field(repr=False)
    subtrees: tuple[tuple[int, ...], ...] = field(repr=False)

    def descendants(self, bone: int) -> list[int]:
        """Every bone below `bone` (not itself), parents before children."""
        return list(self.subtrees[bone][1:])

    def bone_groups(self) -> list[str]:
        """BONE_GROUPS entry of each bone: fingers below a hand, the face below the head,
        the body for the rest."""
        body, fingers, face = BONE_GROUPS
        groups = [body] * len(self.parents)
        for arm in self.arms.values():
            for j in self.descendants(arm.hand):
                groups[j] = fingers
        for j in self.descendants(self.head):
            groups[j] = face
        return groups

    def limb_bones(self) -> list[int]:
        """The body group without the toes (every bone below a foot): the bones whose turns
        move large parts of the surface, in bone order."""
        toes = {j for leg in self.legs.values() for j in self.descendants(leg.foot)}
        return [j for j, group in enumerate(self.bone_groups())
                if group == BONE_GROUPS[0] and j not in toes]


def floor_shift(verts: np.ndarray) -> np.ndarray:
    """(3,) float64: the translation that puts the lowest of `verts` (V, 3, metres, Z up)
    at z = 0 (the rest body standing on the floor)."""
    verts = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    return np.array([0.0, 0.0, -float(verts[:, 2].min())]) if len(verts) else np.zeros(3)


def _children(parents) -> list[list[int]]:
    children = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    return children


def _check_tree(parents, count: int, source: str) -> int:
    parents = [int(p) for p in parents]
    if len(parents) != count:
        raise InputError(f"{source}: {count} bone names but {len(parents)} parents")
    roots = [j for j, p in enumerate(parents) if p < 0]
    if len(roots) != 1:
        raise InputError(f"{source}: a skeleton has one root bone (parent -1), this one "
                         f"has {len(roots)}")
    if any(p >= count for p in parents):
        raise InputError(f"{source}: a parent index is not a bone (there are {count})")
    seen, stack, children = set(), [roots[0]], _children(parents)
    while stack:
        j = stack.pop()
        seen.add(j)
        stack.extend(children[j])
    if len(seen) != count:
        raise InputError(f"{source}: {count - len(seen)} bones are not below the root "
                         "(a parent loop)")
    return roots[0]


def _subtrees(children, root) -> list[list[int]]:
    """Each bone with its descendants."""
    out = [[] for _ in children]
    order, stack = [], [root]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(children[j])
    for j in reversed(order):
        out[j] = [j] + [d for c in children[j] for d in out[c]]
    return out


def _limb_chain(children, subtrees, start) -> list[int]:
    """From `start` through single children (a lone leaf beside the way on counts as a
    helper bone) to where the chain fans out or ends."""
    chain = [start]
    while children[chain[-1]]:
        kids = children[chain[-1]]
        big = max(kids, key=lambda k: len(subtrees[k]))
        others = [k for k in kids if k != big]
        if others and (len(subtrees[big]) < 2 or any(children[k] for k in others)):
            break
        chain.append(big)
    return chain


def _longest_chain(children, subtrees, start) -> list[int]:
    chain = [start]
    while children[chain[-1]]:
        chain.append(max(children[chain[-1]], key=lambda k: len(subtrees[k])))
    return chain


def _nearest_middle(joints, chain, first, last) -> int:
    """The index in (first, last) of the chain joint nearest the middle of the path."""
    along = arc_lengths(joints[chain[first:last + 1]])
    return first + 1 + int(np.argmin(np.abs(along[1:-1] - along[-1] / 2)))


def _named_anchors(bone_names) -> dict[str, int]:
    """CMU / Mixamo joint name ("LeftArm", "LeftUpLeg", ...) -> bone index, from anny's
    names or `guess_bone_map`'s guess for other skeletons (SMPL's, "L_"/".L" ones)."""
    from .retarget import ANNY_BONE_MAP, guess_bone_map

    index = {name: k for k, name in enumerate(bone_names)}
    if all(bone in index for bone in ANNY_BONE_MAP.values()):
        return {role: index[bone] for role, bone in ANNY_BONE_MAP.items()}
    role_of = {bone: role for role, bone in ANNY_BONE_MAP.items()}
    return {role_of[anny]: index[ours] for ours, anny in guess_bone_map(bone_names).items()}


def _anchor_positions(chain, named, side, roles):
    """Positions in `chain` of the named bones, or None unless all are there in order."""
    where = {bone: k for k, bone in enumerate(chain)}
    found = [where.get(named.get(side + role, -1)) for role in roles]
    if any(k is None for k in found) or found != sorted(set(found)):
        return None
    return found


def _arm(chain, named, side, joints, children, subtrees) -> Arm:
    ends_in_leaf = not children[chain[-1]]
    found = _anchor_positions(chain, named, side, ("Arm", "ForeArm", "Hand"))
    if found is None or not (found[2] == len(chain) - 1 or ends_in_leaf):
        hand = len(chain) - 1
        upper = 1 if len(chain) >= 4 else 0
        if hand - upper < 2:
            raise InputError("arm")
        found = [upper, _nearest_middle(joints, chain, upper, hand), hand]
    upper, lower, hand = found
    return Arm(tuple(chain[:upper]), tuple(chain[upper:lower]), tuple(chain[lower:hand]),
               chain[hand], _fingers(chain[hand], children, subtrees, joints))


def _leg(chain, named, side, joints, children, mid) -> Leg:
    found = _anchor_positions(chain, named, side, ("UpLeg", "Leg", "Foot"))
    if found is None or not (found[2] == len(chain) - 1 or not children[chain[-1]]):
        foot = len(chain) - 1
        if not children[chain[-1]] and foot >= 3:
            step = joints[chain[-1]] - joints[chain[-2]]
            if abs(step[2]) < np.linalg.norm(step[:2]):  # a toe: more forward than down
                foot -= 1
        reach = abs(joints[chain[foot], 0] - mid)
        upper = next((k for k in range(foot - 1)
                      if abs(joints[chain[k], 0] - mid) > 0.5 * reach), 0)
        if foot - upper < 2:
            raise InputError("leg")
        found = [upper, _nearest_middle(joints, chain, upper, foot), foot]
    upper, lower, foot = found
    toes = chain[foot + 1:]
    if not toes and len(children[chain[foot]]) == 1:
        toes = [children[chain[foot]][0]]
        while len(children[toes[-1]]) == 1:
            toes.append(children[toes[-1]][0])
    return Leg(tuple(chain[:upper]), tuple(chain[upper:lower]), tuple(chain[lower:foot]),
               chain[foot], tuple(toes))


def _fingers(hand, children, subtrees, joints) -> dict[str, tuple[int, ...]]:
    chains = [_longest_chain(children, subtrees, c) for c in children[hand]]
    if len(chains) < 3:
        return {}
    tips = joints[[c[-1] for c in chains]]
    gaps = np.linalg.norm(tips[:, None] - tips[None], axis=2)
    np.fill_diagonal(gaps, np.inf)
    order = [int(np.argmax(gaps.min(axis=1)))]  # the thumb stands apart
    middles = [joints[c[-3:]].mean(axis=0) for c in chains]
    rest = set(range(len(chains))) - set(order)
    while rest:  # then finger by finger, each beside the last
        order.append(min(rest, key=lambda k: np.linalg.norm(middles[k] - middles[order[-1]])))
        rest.discard(order[-1])
    return {name: tuple(chains[k]) for name, k in zip(FINGER_NAMES, order)}


def _up_chain(children, subtrees, joints, root, mid, height) -> list[int]:
    up = [root]
    while children[up[-1]]:
        kids = children[up[-1]]
        off = {c: abs(joints[subtrees[c], 0].mean() - mid) for c in kids}
        top = {c: joints[subtrees[c], 2].max() for c in kids}
        best = max(kids, key=top.get)
        if top[best] <= joints[up[-1], 2] + 1e-3 * height or \
                (len(kids) > 1 and off[best] > 0.25 * max(off.values())):
            break
        up.append(best)
    return up


def skeleton_layout(bone_names: list[str], parents, rest_joints,
                    source: str = "the skeleton") -> SkeletonLayout:
    """The parts of a body skeleton (module docstring).

    Args:
        bone_names: (J,) names.  parents: (J,) int, -1 for the root.
        rest_joints: (J, 3) rest heads, metres, canonical space (Z up, left on +X).
        source: what to name in errors (e.g. the result folder's skin.npz).
    Raises:
        InputError naming `source` when the skeleton has no up chain with two legs and
        two arms leaving it (or its parents do not form one tree).
    """
    joints = np.asarray(rest_joints, dtype=np.float64).reshape(-1, 3)
    root = _check_tree(parents, len(bone_names), source)
    if len(joints) != len(bone_names):
        raise InputError(f"{source}: {len(bone_names)} bones but {len(joints)} rest joints")
    parents = tuple(int(p) for p in parents)
    children = _children(parents)
    subtrees = _subtrees(children, root)
    mid, height = joints[root, 0], max(float(np.ptp(joints[:, 2])), 1e-6)
    up = _up_chain(children, subtrees, joints, root, mid, height)
    on_up = set(up)
    limbs = [(i, c, SIDES[0] if joints[subtrees[c], 0].mean() > mid else SIDES[1])
             for i, u in enumerate(up[:-1]) for c in children[u]
             if c not in on_up and abs(joints[subtrees[c], 0].mean() - mid) > 1e-3 * height]
    legs, arms = {}, {}
    for side in SIDES:
        mine = [limb for limb in limbs if limb[2] == side]
        if mine:
            legs[side] = min(mine, key=lambda limb: joints[subtrees[limb[1]], 2].min())
            mine.remove(legs[side])
        if mine:
            arms[side] = max(mine, key=lambda limb: np.abs(joints[subtrees[limb[1]], 0]
                                                           - mid).max())
    if len(legs) < 2 or len(arms) < 2:
        raise InputError(f"{source}: found no two legs and two arms leaving the spine "
                         f"(bones {', '.join(bone_names[j] for j in up)} climb the body)")
    hips_at = max(leg[0] for leg in legs.values())
    chest_at = max(arm[0] for arm in arms.values())
    if not hips_at < chest_at < len(up) - 1:
        raise InputError(f"{source}: the arms must leave the spine above the legs and "
                         f"below the head ({bone_names[up[-1]]!r})")
    named = _named_anchors(bone_names)
    parts = {}
    for kind, limb in (("arm", arms), ("leg", legs)):
        for side, (_, start, _) in limb.items():
            chain = _limb_chain(children, subtrees, start)
            try:
                parts[kind, side] = (_arm(chain, named, side, joints, children, subtrees)
                                     if kind == "arm" else
                                     _leg(chain, named, side, joints, children, mid))
            except InputError:
                raise InputError(f"{source}: the {side.lower()} {kind} "
                                 f"({', '.join(bone_names[j] for j in chain)}) is too short "
                                 "to hold its joints") from None
    return SkeletonLayout(parents, tuple(up), up[hips_at], tuple(up[hips_at + 1:chest_at + 1]),
                          tuple(up[chest_at + 1:-1]), up[-1],
                          {side: parts["arm", side] for side in SIDES},
                          {side: parts["leg", side] for side in SIDES},
                          tuple(map(tuple, children)), tuple(map(tuple, subtrees)))
