"""Rigify's human meta-rig fitted to a body skeleton, and which generated bone drives
each of the skeleton's bones. Plain numpy: `scene/rig.py` moves the meta-rig's bones.

The meta-rig's chains are laid along the skeleton's (a `SkeletonLayout`): the torso's four
bones (spine .. spine.003) from the hips to the base of the neck, the neck's two
(spine.004, spine.005) up to the head joint, the head (spine.006) up to the top of the
body; shoulder, upper arm, forearm, hand, palms and fingers; thigh, shin, foot, toe and
heel. A chain of the meta-rig takes the skeleton's joints where it has as many or more
(spread evenly, the ends kept), else points evenly spaced along it. Each skeleton bone
then follows the generated deform bone (DEF-...) of the meta-rig bone it lies in: every
bone below a foot (anny's toes) the toe's, a leg's hip bones (anny's pelvis.L) the first
torso bone's, the up-chain bones below the hips the rig's root, and any other bone with
no counterpart (anny's eyes) its nearest ancestor's. An arm or leg gets as many Rigify
segments as the longer of its upper and lower part has skeleton bones, at most three, so
anny's twist bones follow Rigify's twist segments.

Rest positions are the armature's (on the floor: see `skeleton_layout.floor_shift`);
`verts`, the rest body in the same space, places the top of the head, the heels and the
tips of the toes, which no joint marks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..geometry.polyline import arc_lengths
from ..spacing import evenly_spaced
from .skeleton_layout import SIDES, SkeletonLayout

DEF_PREFIX = "DEF-"
ROOT_BONE = "root"  # the generated rig's root control
TORSO = ("spine", "spine.001", "spine.002", "spine.003")
NECK = ("spine.004", "spine.005")
HEAD = "spine.006"
FINGER_BONES = {"Thumb": "thumb", "Index": "f_index", "Middle": "f_middle", "Ring": "f_ring",
                "Pinky": "f_pinky"}
PALMS = {"Index": "palm.01", "Middle": "palm.02", "Ring": "palm.03", "Pinky": "palm.04"}
MAX_SEGMENTS = 3
MIN_LENGTH = 0.005  # metres; shorter meta-rig bones are lengthened (Blender drops empty ones)


@dataclass(frozen=True)
class MetarigFit:
    """bones: meta-rig bone -> (head (3,), tail (3,)) float64, metres, armature space; the
    meta-rig's other bones (the face, breasts, pelvis, missing fingers) are to be removed.
    segments: limb bone ("upper_arm.L", "thigh.R", ...) -> its Rigify `segments`.
    follows: for each skeleton bone, the generated rig's bone it follows."""

    bones: dict[str, tuple[np.ndarray, np.ndarray]]
    segments: dict[str, int]
    follows: list[str]


def def_name(bone: str, segment: int = 0) -> str:
    """The generated deform bone of meta-rig `bone` (segment k > 0: `bone.00k`)."""
    return DEF_PREFIX + bone + (f".{segment:03d}" if segment else "")


def _fit_chain(points: np.ndarray, bones: int) -> tuple[np.ndarray, np.ndarray]:
    """(bones + 1, 3) joints on the polyline `points` (n, 3), and for each of its n - 1
    segments the chain bone its start lies in."""
    along = arc_lengths(points)
    distinct = [0]
    for k in range(1, len(points)):
        if along[k] > along[distinct[-1]] + 1e-4:
            distinct.append(k)
    if len(distinct) - 1 >= bones:
        picks = np.asarray(distinct)[evenly_spaced(len(distinct), bones + 1)]
        at, joints = along[picks], points[picks]
    else:
        at = np.linspace(0.0, along[-1], bones + 1)
        joints = np.stack([np.interp(at, along[distinct], points[distinct, c])
                           for c in range(3)], axis=1)
    owner = np.clip(np.searchsorted(at, along[:-1], side="right") - 1, 0, bones - 1)
    return joints, owner


def _tip(joints, chain, before) -> np.ndarray:
    """A point past the last bone of `chain`, 0.8 of its predecessor's length further."""
    last = joints[chain[-1]]
    previous = joints[chain[-2]] if len(chain) > 1 else before
    return last + 0.8 * (last - previous)


class _Fitter:
    def __init__(self, layout: SkeletonLayout, joints: np.ndarray, verts):
        self.layout, self.joints, self.verts = layout, joints, verts
        self.bones: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.segments: dict[str, int] = {}
        self.follows: list[str | None] = [None] * len(joints)

    def chain(self, names, points, segments_of):
        fitted, owner = _fit_chain(points, len(names))
        for k, name in enumerate(names):
            self.bones[name] = (fitted[k], fitted[k + 1])
        for j, m in zip(segments_of, owner):
            self.follows[j] = def_name(names[m])

    def limb_part(self, name, part, head, tail, segments):
        self.bones[name] = (head, tail)
        for i, j in enumerate(part):
            self.follows[j] = def_name(name, min(i * segments // len(part), segments - 1))

    def torso(self):
        lay, J = self.layout, self.joints
        self.chain(TORSO, J[[lay.hips, *lay.spine, lay.neck[0]]], [lay.hips, *lay.spine])
        self.chain(NECK, J[[*lay.neck, lay.head]], lay.neck)
        head = J[lay.head]
        top = self.verts[:, 2].max() if self.verts is not None else \
            head[2] + 1.5 * np.linalg.norm(head - J[lay.neck[0]])
        self.bones[HEAD] = (head, np.array([head[0], head[1], max(top, head[2] + 0.05)]))
        self.follows[lay.head] = def_name(HEAD)
        for j in lay.up[:lay.up.index(lay.hips)]:
            self.follows[j] = ROOT_BONE

    def arm(self, side: str):
        arm, J, s = self.layout.arms[side], self.joints, "." + side[0]
        segments = int(np.clip(max(len(arm.upper), len(arm.lower)), 1, MAX_SEGMENTS))
        self.segments["upper_arm" + s] = segments
        shoulder = J[arm.upper[0]]
        start = J[arm.clavicle[0]] if arm.clavicle else \
            J[self.layout.spine[-1]] + 0.3 * (shoulder - J[self.layout.spine[-1]])
        self.bones["shoulder" + s] = (start, shoulder)
        for j in arm.clavicle:
            self.follows[j] = def_name("shoulder" + s)
        elbow, wrist = J[arm.lower[0]], J[arm.hand]
        self.limb_part("upper_arm" + s, arm.upper, shoulder, elbow, segments)
        self.limb_part("forearm" + s, arm.lower, elbow, wrist, segments)
        knuckles = [J[chain[-3] if len(chain) >= 3 else chain[0]]
                    for name, chain in arm.fingers.items() if name in PALMS]
        children = self.layout.children[arm.hand]
        end = np.mean(knuckles, axis=0) if knuckles else J[children[0]] if children else \
            wrist + 0.4 * (wrist - elbow)
        self.bones["hand" + s] = (wrist, end)
        self.follows[arm.hand] = def_name("hand" + s)
        for name, chain in arm.fingers.items():
            phalanges, before = chain[-3:], chain[:-3]
            points = np.concatenate([J[list(phalanges)], [_tip(J, chain, wrist)]])
            names = tuple(f"{FINGER_BONES[name]}.0{k}{s}" for k in (1, 2, 3))
            self.chain(names, points, phalanges)
            if name in PALMS:
                palm = PALMS[name] + s
                base = J[before[-1]] if before else wrist + 0.25 * (points[0] - wrist)
                self.bones[palm] = (base, points[0])
                for j in before:
                    self.follows[j] = def_name(palm)

    def leg(self, side: str):
        leg, J, s = self.layout.legs[side], self.joints, "." + side[0]
        segments = int(np.clip(max(len(leg.upper), len(leg.lower)), 1, MAX_SEGMENTS))
        self.segments["thigh" + s] = segments
        hip, knee, ankle = J[leg.upper[0]], J[leg.lower[0]], J[leg.foot]
        self.limb_part("thigh" + s, leg.upper, hip, knee, segments)
        self.limb_part("shin" + s, leg.lower, knee, ankle, segments)
        for j in leg.hip:
            self.follows[j] = def_name(TORSO[0])
        children = list(self.layout.children[leg.foot])
        ball = J[leg.toes[0]] if leg.toes else J[children].mean(axis=0) if children else \
            ankle + np.array([0.0, -0.1, -0.05])
        toe, heel, width, floor = self.foot_ends(ankle, ball)
        self.bones["foot" + s] = (ankle, ball)
        self.bones["toe" + s] = (ball, toe)
        outward = np.array([1.0 if side == SIDES[0] else -1.0, 0.0, 0.0])
        heel = np.array([ankle[0], heel, floor])
        self.bones["heel.02" + s] = (heel - 0.5 * width * outward, heel + 0.5 * width * outward)
        self.follows[leg.foot] = def_name("foot" + s)
        for j in self.layout.descendants(leg.foot):
            self.follows[j] = def_name("toe" + s)

    def foot_ends(self, ankle, ball):
        """(toe tip (3,), heel's y, heel width, floor z) of the foot at `ankle`."""
        forward = ball - ankle
        forward[2] = 0.0
        if self.verts is not None:
            v = self.verts
            near = v[(v[:, 2] < ankle[2]) & (np.linalg.norm(v[:, :2] - ankle[:2], axis=1) < 0.25)
                     & (np.sign(v[:, 0] - self.joints[self.layout.hips, 0])
                        == np.sign(ankle[0] - self.joints[self.layout.hips, 0]))]
            if len(near) > 3:
                tip = np.array([ball[0], near[:, 1].min(), ball[2]])
                return (tip, near[:, 1].max(), 0.5 * float(np.ptp(near[:, 0])),
                        float(near[:, 2].min()))
        return (ball + 0.6 * forward, ankle[1] - 0.3 * forward[1], 0.08,
                min(ball[2], ankle[2]) - 0.02)

    def rest(self):
        """Bones with no counterpart follow their nearest ancestor's."""
        parents = self.layout.parents
        for j in range(len(parents)):
            k = j
            while self.follows[k] is None and parents[k] >= 0:
                k = parents[k]
            self.follows[j] = self.follows[k] or ROOT_BONE


def _lengthened(head, tail):
    if np.linalg.norm(tail - head) >= MIN_LENGTH:
        return head, tail
    return head, head + np.array([0.0, 0.0, MIN_LENGTH])


def check_fits(layout: SkeletonLayout, source: str = "the skeleton") -> None:
    """Raise InputError naming `source` when Rigify's meta-rig cannot be fitted to `layout`:
    its neck needs at least one bone between the chest and the head."""
    if not layout.neck:
        raise InputError(f"{source}: a Rigify rig needs neck bones between the chest and "
                         "the head")


def fit_metarig(layout: SkeletonLayout, rest_joints, verts=None,
                source: str = "the skeleton") -> MetarigFit:
    """Rigify's human meta-rig on a skeleton (module docstring).

    Args:
        layout: the skeleton's parts.  rest_joints: (J, 3) rest heads, metres.
        verts: (V, 3) the rest body in the same space, or None (guessed ends).
        source: what to name in errors.
    Raises:
        InputError naming `source` when the skeleton has no neck bone (`check_fits`).
    """
    joints = np.asarray(rest_joints, dtype=np.float64).reshape(-1, 3)
    verts = None if verts is None else np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    check_fits(layout, source)
    fitter = _Fitter(layout, joints, verts)
    fitter.torso()
    for side in SIDES:
        fitter.arm(side)
        fitter.leg(side)
    fitter.rest()
    bones = {name: _lengthened(np.asarray(h, float), np.asarray(t, float))
             for name, (h, t) in fitter.bones.items()}
    return MetarigFit(bones, fitter.segments, list(fitter.follows))
