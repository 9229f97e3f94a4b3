"""What each rig of Build Scene (`core.rig_kinds`) makes of a skeleton's bones, worked
out from the skeleton alone: the armature's name of each bone and its bone collection.
`scene/rig.py` builds the armature from it; a skeleton a rig cannot be made for fails
here with an InputError naming the result's skin.npz, before the slow half of a build.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError
from ..io.layout import load_npz
from ..io.result import SKIN_NPZ, read_info
from ..rig_kinds import rig_kind
from .engine_names import ENGINES, engine_bone_names
from .metarig_fit import check_fits
from .skeleton_layout import BONE_GROUPS, SkeletonLayout, skeleton_layout


@dataclass(frozen=True)
class RigBones:
    """kind: the `core.rig_kinds` name.  names: (J,) the armature's name of each of the
    skeleton's bones (its own, or an engine's: `core.body.engine_names`).  groups: (J,)
    each bone's collection (a `skeleton_layout.BONE_GROUPS` entry).  layout: the
    skeleton's parts; None for the "body" rig of a skeleton whose parts are not found
    (every bone then in "Body")."""

    kind: str
    names: list[str]
    groups: list[str]
    layout: SkeletonLayout | None


def rig_bones(bone_names, parents, rest_joints, kind: str,
              source: str = "the skeleton") -> RigBones:
    """The bones of rig `kind` for a skeleton.

    Args:
        bone_names: (J,) names.  parents: (J,) int, -1 for the root.
        rest_joints: (J, 3) rest heads, metres, canonical space.
        kind: a `core.rig_kinds` name.  source: what to name in errors.
    Raises:
        InputError: `kind` is not a rig; or, for every rig but "body", the skeleton's
            parts are not found (`skeleton_layout`); or, for "rigify", Rigify's meta-rig
            does not fit it (`metarig_fit.check_fits`: no neck).
    """
    rig_kind(kind)
    names = [str(name) for name in bone_names]
    try:
        layout = skeleton_layout(names, parents, rest_joints, source=source)
    except InputError:
        if kind != "body":
            raise
        return RigBones(kind, names, [BONE_GROUPS[0]] * len(names), None)
    if kind in ENGINES:
        names = engine_bone_names(names, layout, kind)
    if kind == "rigify":
        check_fits(layout, source)
    return RigBones(kind, names, layout.bone_groups(), layout)


def result_rig_bones(result, kind: str) -> RigBones:
    """`rig_bones` of a `core.io.result.ResultFolder`'s skeleton, errors naming its
    skin.npz ("the skeleton" when it has no path)."""
    path = getattr(result, "path", None)
    source = str(Path(path) / SKIN_NPZ) if path else "the skeleton"
    return rig_bones(result.bone_names, result.parents, result.rest_joints, kind, source)


def read_rig_bones(result_dir: str | os.PathLike, kind: str) -> RigBones:
    """`rig_bones` of the skeleton in the result folder's skin.npz, read on its own (Build
    Scene checks the rig with it before loading the rest). Raises InputError naming the
    file when the folder is not a result (`read_info`), or its skin.npz is unreadable or
    lacks the skeleton."""
    read_info(result_dir)
    path = Path(result_dir) / SKIN_NPZ
    skin = load_npz(path)
    for key in ("bone_names", "parents", "rest_joints"):
        if key not in skin:
            raise InputError(f"{path}: missing '{key}'")
    return rig_bones(skin["bone_names"].tolist(), skin["parents"], skin["rest_joints"], kind,
                     str(path))
