"""Cloth simulation set-up: garment = cloth (after its armature), body = collider.

The garment keeps following the skeleton where it hugs the body (a pin group weighted by
how close each garment vertex sits to the body at rest) and simulates where it is loose.
The cloth settings come from the garment kind the artist picks (core/garment_kinds.py).
"""

from __future__ import annotations

import bpy
import numpy as np

PIN_GROUP = "cloth_pin"


def pin_weights(garment_rest: np.ndarray, body_rest: np.ndarray, tight: float,
                loose: float) -> np.ndarray:
    """Per garment vertex: 1 within `tight` metres of the body, 0 beyond `loose`, smooth
    in between. Distances are to the nearest body vertex (dense enough at our sizes)."""
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(body_rest).query(garment_rest)
    t = np.clip((loose - distance) / max(loose - tight, 1e-6), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _rest_coordinates(obj) -> np.ndarray:
    co = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def apply_preset(settings, preset) -> None:
    """Mass and stiffnesses of a `core.garment_kinds.ClothPreset` onto Blender's
    ClothSettings (the cloth set-up here and the synthetic sequences' simulation share it)."""
    settings.mass = preset.mass
    settings.tension_stiffness = preset.tension
    settings.compression_stiffness = preset.compression
    settings.shear_stiffness = preset.shear
    settings.bending_stiffness = preset.bending


def prepare_cloth(garment, body, preset: str = "shirt", tight: float = 0.01,
                  loose: float = 0.04, frame_start: int | None = None,
                  frame_end: int | None = None):
    """Add Collision to `body` and Cloth (with a pin group) to `garment`; returns the cloth
    modifier. `preset` is a key of `core.garment_kinds.GARMENT_KINDS`. Both objects must
    already carry their Armature modifiers."""
    from ..core.garment_kinds import garment_kind

    scene = bpy.context.scene
    settings_preset = garment_kind(preset).cloth
    weights = pin_weights(_rest_coordinates(garment), _rest_coordinates(body), tight, loose)
    group = garment.vertex_groups.get(PIN_GROUP) or garment.vertex_groups.new(name=PIN_GROUP)
    group.remove(list(range(len(weights))))
    pinned = np.flatnonzero(weights > 0)
    for value in np.unique(np.round(weights[pinned], 3)):
        members = pinned[np.round(weights[pinned], 3) == value]
        group.add(members.tolist(), float(value), 'REPLACE')

    if not any(m.type == 'COLLISION' for m in body.modifiers):
        body.modifiers.new("Collision", 'COLLISION')
    body.collision.thickness_outer = 0.005
    body.collision.cloth_friction = 5.0

    cloth = next((m for m in garment.modifiers if m.type == 'CLOTH'), None) \
        or garment.modifiers.new("Cloth", 'CLOTH')
    s = cloth.settings
    apply_preset(s, settings_preset)
    s.air_damping = settings_preset.air_damping
    s.quality = settings_preset.quality
    s.vertex_group_mass = PIN_GROUP
    s.pin_stiffness = 1.0
    collision = cloth.collision_settings
    collision.use_collision = True
    collision.distance_min = 0.005
    collision.use_self_collision = False
    cache = cloth.point_cache
    cache.frame_start = scene.frame_start if frame_start is None else frame_start
    cache.frame_end = scene.frame_end if frame_end is None else frame_end
    return cloth
