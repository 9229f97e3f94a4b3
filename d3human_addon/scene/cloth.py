"""Cloth simulation set-up: garment = cloth (after its armature), body = collider.

The garment follows the skeleton where it is held (a pin group: the hugging band around
its top loop, tight cuffs and the shoulders, `core.geometry.pinning`) and simulates
everywhere else. The cloth settings come from the garment kind the artist picks
(core/garment_kinds.py).
"""

from __future__ import annotations

import bpy
import numpy as np

from .objects import select_only

PIN_GROUP = "cloth_pin"
DEFAULT_HUG = 0.02          # metres: a garment vertex this close to the body hugs it
DEFAULT_PIN_WIDTH = 0.045   # metres: reach of the pinned band from a support (and falloff)
# Goal-spring stiffness of the falloff (weights below 1); weight 1 is pinned exactly.
PIN_STIFFNESS = 1.0
# The solver keeps cloth distance_min + thickness_outer off the skin.
CLOTH_DISTANCE = 0.005
BODY_THICKNESS = 0.005


def _world_mesh(obj) -> tuple[np.ndarray, np.ndarray]:
    """Rest (undeformed) vertices in world space, (V, 3) float64 metres, and the mesh's
    triangles, (F, 3) int64."""
    mesh = obj.data
    co = np.empty(len(mesh.vertices) * 3, np.float64)
    mesh.vertices.foreach_get("co", co)
    matrix = np.array(obj.matrix_world, np.float64)
    verts = co.reshape(-1, 3) @ matrix[:3, :3].T + matrix[:3, 3]
    mesh.calc_loop_triangles()
    tris = np.empty(len(mesh.loop_triangles) * 3, np.int64)
    mesh.loop_triangles.foreach_get("vertices", tris)
    return verts, tris.reshape(-1, 3)


def write_pin_group(obj, weights: np.ndarray):
    """Replace the pin vertex group of obj with (V,) weights in [0, 1]; returns the group,
    made the active one (what Weight Paint shows)."""
    group = obj.vertex_groups.get(PIN_GROUP) or obj.vertex_groups.new(name=PIN_GROUP)
    group.remove(list(range(len(obj.data.vertices))))
    # One call per distinct weight; 1/1024 steps keep the count small (weight 1 stays exact).
    quantized = np.round(np.asarray(weights, np.float64) * 1024).astype(np.int64)
    for value in np.unique(quantized[quantized > 0]):
        group.add(np.flatnonzero(quantized == value).tolist(), float(value) / 1024, 'REPLACE')
    obj.vertex_groups.active_index = group.index
    return group


def read_pin_weights(obj) -> np.ndarray:
    """(V,) float64 weights of obj's pin group (0 where a vertex is not in it)."""
    group = obj.vertex_groups.get(PIN_GROUP)
    weights = np.zeros(len(obj.data.vertices))
    if group is None:
        return weights
    for v in obj.data.vertices:
        for g in v.groups:
            if g.group == group.index:
                weights[v.index] = g.weight
    return weights


def preview_pins(garment) -> None:
    """Show the pin band: garment active, in Weight Paint on its pin group. Nothing to show
    (and no mode to switch) in background mode."""
    group = garment.vertex_groups.get(PIN_GROUP)
    if group is not None:
        garment.vertex_groups.active_index = group.index
    if bpy.app.background:
        return
    view_layer = bpy.context.view_layer
    if view_layer.objects.active is not None and view_layer.objects.active.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')
    select_only([garment], view_layer)
    bpy.ops.object.mode_set(mode='WEIGHT_PAINT')


def apply_preset(settings, preset) -> None:
    """Mass and stiffnesses of a `core.garment_kinds.ClothPreset` onto Blender's
    ClothSettings (the cloth set-up here and the synthetic sequences' simulation share it)."""
    settings.mass = preset.mass
    settings.tension_stiffness = preset.tension
    settings.compression_stiffness = preset.compression
    settings.shear_stiffness = preset.shear
    settings.bending_stiffness = preset.bending


# What a garment the build did not name (a swapped one) is simulated as.
FALLBACK_KIND = "shirt"


def garment_kind_of(garment) -> str:
    """The kind Build Scene named `garment` (`scene.build.GARMENT_KIND`), else FALLBACK_KIND."""
    from .build import GARMENT_KIND

    return garment.get(GARMENT_KIND, FALLBACK_KIND)


def prepare_cloth(garment, body, preset: str | None = None, tight: float = DEFAULT_HUG,
                  pin_width: float = DEFAULT_PIN_WIDTH, frame_start: int | None = None,
                  frame_end: int | None = None):
    """Add Collision to `body` and Cloth (with a pin group) to `garment`; returns the cloth
    modifier. `preset` is a key of `core.garment_kinds.GARMENT_KINDS`; None: the kind the
    build named the garment (`garment_kind_of`). Both objects must already carry their
    Armature modifiers.

    Each connected piece of the garment is pinned where it is held: vertices within
    `tight` metres of the body surface and within `pin_width` metres of the piece's top
    loop, a tight loop or its shoulders, fading out over one more `pin_width`
    (`core.geometry.pinning.pin_weights`, on the rest shapes, world Z up). The pin group
    is left active on the garment.
    """
    from ..core.garment_kinds import garment_kind
    from ..core.geometry.pinning import pin_weights

    scene = bpy.context.scene
    settings_preset = garment_kind(preset or garment_kind_of(garment)).cloth
    weights = pin_weights(*_world_mesh(garment), *_world_mesh(body), hug=tight,
                          width=pin_width)
    write_pin_group(garment, weights)

    if not any(m.type == 'COLLISION' for m in body.modifiers):
        body.modifiers.new("Collision", 'COLLISION')
    body.collision.thickness_outer = BODY_THICKNESS
    body.collision.cloth_friction = 5.0
    # Single-sided (the body is closed and wound outward): cloth found behind the skin is
    # pushed out along the normal rather than to the nearer side.
    body.collision.use_culling = True

    cloth = next((m for m in garment.modifiers if m.type == 'CLOTH'), None) \
        or garment.modifiers.new("Cloth", 'CLOTH')
    s = cloth.settings
    apply_preset(s, settings_preset)
    s.air_damping = settings_preset.air_damping
    s.quality = settings_preset.quality
    s.vertex_group_mass = PIN_GROUP
    s.pin_stiffness = PIN_STIFFNESS
    collision = cloth.collision_settings
    collision.use_collision = True
    collision.distance_min = CLOTH_DISTANCE
    collision.use_self_collision = False
    cache = cloth.point_cache
    cache.frame_start = scene.frame_start if frame_start is None else frame_start
    cache.frame_end = scene.frame_end if frame_end is None else frame_end
    return cloth
