"""Deform-bone names that game engines and retargeting tools know: Mixamo's and Unreal's
mannequin's, given to the bones of a `core.body.skeleton_layout.SkeletonLayout`.

Which bone gets which name follows the layout (hips, spine, neck, head; per side clavicle,
upper arm, forearm, hand, fingers, thigh, shin, foot, a single toe chain):

- spine: Mixamo has three bones (Spine, Spine1, Spine2), spread from the first spine bone
  to the chest; Unreal up to five (spine_01 ...), in order, spread when there are more.
- the first bone of each limb part takes the part's name; Unreal names the others of the
  upper arm, forearm, thigh and shin as its twist bones (upperarm_twist_01_l, ...).
- fingers: the last three bones of a finger are its phalanges 1-3 (Mixamo
  LeftHandIndex1, Unreal index_01_l); Unreal names the bone before them, where there is
  one, the finger's metacarpal (index_metacarpal_l; not the thumb's).

Every other bone (anny's pelvis.L, toes, eyes, ...) keeps its own name, numbered .001 if
an engine name took it.
"""

from __future__ import annotations

from ..naming import unique_name
from ..spacing import evenly_spaced
from .skeleton_layout import FINGER_NAMES, SkeletonLayout

ENGINES = ("mixamo", "unreal")
MIXAMO_PREFIX = "mixamorig:"


def _spread(bones, slots: int) -> list[int]:
    """Up to `slots` of `bones`, first and last kept, evenly between."""
    return [bones[k] for k in evenly_spaced(len(bones), slots)]


def _mixamo(layout: SkeletonLayout) -> dict[int, str]:
    names = {layout.hips: "Hips", layout.head: "Head"}
    spine = _spread(layout.spine, 3)
    names.update({j: name for j, name in zip(spine, ("Spine", "Spine1", "Spine2"))})
    if layout.neck:
        names[layout.neck[0]] = "Neck"
    for side in layout.arms:
        arm, leg = layout.arms[side], layout.legs[side]
        for part, name in ((arm.clavicle, "Shoulder"), (arm.upper, "Arm"),
                           (arm.lower, "ForeArm"), (leg.upper, "UpLeg"), (leg.lower, "Leg"),
                           (leg.toes, "ToeBase")):
            if part:
                names[part[0]] = side + name
        names[arm.hand], names[leg.foot] = side + "Hand", side + "Foot"
        for finger, chain in arm.fingers.items():
            for k, j in enumerate(chain[-3:]):
                names[j] = f"{side}Hand{finger}{k + 1}"
    return {j: MIXAMO_PREFIX + name for j, name in names.items()}


def _unreal(layout: SkeletonLayout) -> dict[int, str]:
    names = {layout.hips: "pelvis", layout.head: "head"}
    if layout.up[0] != layout.hips:  # a bone below the hips (at the floor): Unreal's root
        names[layout.up[0]] = "root"
    names.update({j: f"spine_{k + 1:02d}" for k, j in enumerate(_spread(layout.spine, 5))})
    names.update({j: f"neck_{k + 1:02d}" for k, j in enumerate(layout.neck[:2])})
    for side in layout.arms:
        s = side[0].lower()
        arm, leg = layout.arms[side], layout.legs[side]
        for part, name in ((arm.upper, "upperarm"), (arm.lower, "lowerarm"),
                           (leg.upper, "thigh"), (leg.lower, "calf")):
            names[part[0]] = f"{name}_{s}"
            names.update({j: f"{name}_twist_{k + 1:02d}_{s}" for k, j in enumerate(part[1:])})
        if arm.clavicle:
            names[arm.clavicle[0]] = f"clavicle_{s}"
        if leg.toes:
            names[leg.toes[0]] = f"ball_{s}"
        names[arm.hand], names[leg.foot] = f"hand_{s}", f"foot_{s}"
        for finger, chain in arm.fingers.items():
            finger = finger.lower()
            for k, j in enumerate(chain[-3:]):
                names[j] = f"{finger}_{k + 1:02d}_{s}"
            if len(chain) > 3 and finger != FINGER_NAMES[0].lower():
                names[chain[-4]] = f"{finger}_metacarpal_{s}"
    return names


def engine_bone_names(bone_names: list[str], layout: SkeletonLayout, engine: str) -> list[str]:
    """The name of each bone (in `bone_names`' order) for `engine` (one of ENGINES); the
    bones without a counterpart keep theirs, made unique."""
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    given = (_mixamo if engine == "mixamo" else _unreal)(layout)
    taken = set(given.values())
    out = []
    for j, own in enumerate(bone_names):
        if j in given:
            out.append(given[j])
            continue
        name = unique_name(own, taken)
        taken.add(name)
        out.append(name)
    return out
