"""The rigs Build Scene makes, one row each: `d3human build-blend --rig` and the panel's Rig
menu list RIG_KINDS; `scene/rig.py` builds them.

Plain data that imports nothing heavy, so the command line lists the choices without numpy
or bpy and the Blender side reads them at module import time.
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import InputError


@dataclass(frozen=True)
class RigKind:
    """name: the `--rig` value (the operator's enum id is its upper case).
    label, description: what the menu shows."""

    name: str
    label: str
    description: str


DEFAULT_RIG = "body"
RIG_KINDS: dict[str, RigKind] = {kind.name: kind for kind in (
    RigKind("body", "Body Model",
            "The body model's bones and names, in Body, Fingers and Face bone collections "
            "(fingers and face hidden)"),
    RigKind("mixamo", "Mixamo Names",
            "Deform bones and vertex groups named as Mixamo's (mixamorig:Hips, "
            "mixamorig:LeftArm, ...); bones without a Mixamo counterpart keep their names"),
    RigKind("unreal", "Unreal Names",
            "Deform bones and vertex groups named as Unreal's mannequin (pelvis, spine_01, "
            "upperarm_l, ...); bones without a counterpart keep their names"),
    RigKind("rigify", "Rigify Controls",
            "The body model's bones driven by a Rigify control rig generated from a meta-rig "
            "fitted to the reconstruction's joints"),
)}


def rig_kind(name: str) -> RigKind:
    """The row called `name`; InputError listing the choices otherwise."""
    if name not in RIG_KINDS:
        raise InputError(f"unknown rig {name!r}; choose one of {', '.join(RIG_KINDS)}")
    return RIG_KINDS[name]
