"""Cloth set-up: a skirt pinned at its waistband swings when the body side-steps and turns,
without entering the body; the menu's kinds are the cloth settings."""

import math

import bpy
import numpy as np
import pytest

from d3human_addon.core.errors import InputError
from d3human_addon.core.garment_kinds import GARMENT_KINDS
from d3human_addon.scene import armature, cloth, objects

BODY_R, BODY_TOP = 0.15, 1.2
WAIST, HEM = 0.9, 0.45


def revolve(radii, heights, segments=48, capped=False):
    """Rings of a profile (one radius and height per ring, top first) around the Z axis:
    an open tube, or closed with a pole at either end; faces wound outward."""
    angles = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    verts = np.array([[r * math.cos(a), r * math.sin(a), z]
                      for r, z in zip(radii, heights) for a in angles])
    faces = []
    for ring in range(len(radii) - 1):
        for s in range(segments):
            a, b = ring * segments + s, ring * segments + (s + 1) % segments
            faces += [[a, a + segments, b], [b, a + segments, b + segments]]
    if capped:
        top, bottom, last = len(verts), len(verts) + 1, (len(radii) - 1) * segments
        verts = np.vstack([verts, [[0, 0, heights[0]], [0, 0, heights[-1]]]])
        for s in range(segments):
            faces.append([top, s, (s + 1) % segments])
            faces.append([bottom, last + (s + 1) % segments, last + s])
    return verts, np.array(faces)


def tube(radius, z0, z1, segments=48, rings=24, capped=False):
    """A cylinder around the Z axis: open tube, or closed with fan caps (also used by
    test_scene_export.py)."""
    angles = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    zs = np.linspace(z0, z1, rings)
    verts = np.array([[radius * math.cos(a), radius * math.sin(a), z] for z in zs
                      for a in angles])
    faces = []
    for r in range(rings - 1):
        for s in range(segments):
            a, b = r * segments + s, r * segments + (s + 1) % segments
            c, d = a + segments, b + segments
            faces += [[a, b, d], [a, d, c]]
    if capped:
        bottom, top = len(verts), len(verts) + 1
        verts = np.vstack([verts, [[0, 0, z0], [0, 0, z1]]])
        last = (rings - 1) * segments
        for s in range(segments):
            faces.append([bottom, (s + 1) % segments, s])
            faces.append([top, last + s, last + (s + 1) % segments])
    return verts, np.array(faces)


def turning_motion(frames):
    """One bone at the origin turning about Z and rising 2 cm over the frames (also used
    by test_scene_export.py)."""
    T = np.tile(np.eye(4), (frames, 1, 1, 1))
    for f in range(frames):
        angle = math.radians(3.0 * f)
        T[f, 0, :3, :3] = [[math.cos(angle), -math.sin(angle), 0],
                           [math.sin(angle), math.cos(angle), 0], [0, 0, 1]]
        T[f, 0, 2, 3] = 0.002 * f
    return T


def body_mesh():
    return revolve(np.full(13, BODY_R), np.linspace(BODY_TOP, 0.0, 13), capped=True)


def skirt_mesh():
    """1 cm off the body over its top 8 cm, then flaring to a 30 cm hem."""
    z = np.linspace(WAIST, HEM, 31)
    flare = np.clip((WAIST - 0.08 - z) / (WAIST - 0.08 - HEM), 0.0, 1.0)
    return revolve(BODY_R + 0.01 + 0.14 * flare, z)


def side_step_and_turn(frames):
    """One bone at the origin: still for 4 frames, then within 8 frames a 20 cm step along
    X and a 60 degree turn about Z, then still again. (F, 1, 4, 4) world transforms."""
    T = np.tile(np.eye(4), (frames, 1, 1, 1))
    for f in range(frames):
        t = min(max((f - 4) / 8, 0.0), 1.0)
        s = t * t * (3 - 2 * t)
        angle = math.radians(60.0 * s)
        T[f, 0, :3, :3] = [[math.cos(angle), -math.sin(angle), 0],
                           [math.sin(angle), math.cos(angle), 0], [0, 0, 1]]
        T[f, 0, 0, 3] = 0.2 * s
    return T


def _skinned_scene(collection, frames):
    rig = armature.build_armature("rig", ["root"], np.array([-1]), np.zeros((1, 3)),
                                  collection)
    motion = side_step_and_turn(frames)
    armature.animate_armature(rig, ["root"], np.array([-1]), motion)
    body = objects.mesh_object("body", *body_mesh(), collection)
    skirt_v, skirt_f = skirt_mesh()
    garment = objects.mesh_object("skirt", skirt_v, skirt_f, collection)
    for obj in (body, garment):
        objects.set_vertex_groups(obj, ["root"], np.ones((len(obj.data.vertices), 1)))
        armature.bind_to_armature(obj, rig)
    return motion, body, garment, skirt_v


def _evaluated_world(obj) -> np.ndarray:
    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    co = np.empty(len(evaluated.data.vertices) * 3)
    evaluated.data.vertices.foreach_get("co", co)
    world = np.array(evaluated.matrix_world)
    return co.reshape(-1, 3) @ world[:3, :3].T + world[:3, 3]


def _play(scene, obj, frames) -> np.ndarray:
    """(F, V, 3) world positions of obj at frames 0..F-1, stepped in order."""
    out = []
    for frame in range(frames):
        scene.frame_set(frame)
        out.append(_evaluated_world(obj))
    return np.stack(out)


def test_skirt_swings_from_its_waistband_without_entering_the_body(clean_scene):
    frames = 31
    scene = clean_scene
    scene.frame_start, scene.frame_end = 0, frames - 1
    motion, body, garment, rest = _skinned_scene(objects.ensure_collection("swing"), frames)
    modifier = cloth.prepare_cloth(garment, body, preset="skirt")
    assert [m.type for m in garment.modifiers] == ['ARMATURE', 'CLOTH']
    assert [m.type for m in body.modifiers] == ['ARMATURE', 'COLLISION']
    assert modifier.point_cache.frame_end == frames - 1
    assert garment.vertex_groups.active.name == cloth.PIN_GROUP

    weights = cloth.read_pin_weights(garment)
    z = rest[:, 2]
    assert (weights > 0).mean() < 0.25, (weights > 0).mean()
    assert (weights[z > WAIST - 0.03] == 1.0).all() and (weights[z < 0.75] == 0.0).all()
    simulated = _play(scene, garment, frames)
    modifier.show_viewport = False
    skinned = _play(scene, garment, frames)                     # the same, cloth disabled
    np.testing.assert_allclose(skinned, np.einsum("fij,vj->fvi", motion[:, 0, :3, :3], rest)
                               + motion[:, None, 0, :3, 3], atol=1e-5)
    assert np.isfinite(simulated).all()
    assert np.linalg.norm(np.diff(simulated, axis=0), axis=2).max() < 0.1   # no explosion

    hem, waistband = z < HEM + 1e-6, weights == 1.0
    offset = simulated - skinned
    hem_offset = np.linalg.norm(offset[:, hem], axis=2).mean(axis=1)
    hem_lag = offset[:, hem, 0].mean(axis=1)                 # along the step (+X)
    # In the body's frame the body is the upright cylinder it was built as.
    local = np.einsum("fvi,fij->fvj", simulated - motion[:, None, 0, :3, 3],
                      motion[:, 0, :3, :3])
    beside = (local[..., 2] > 0.0) & (local[..., 2] < BODY_TOP)
    clearance = np.where(beside, np.linalg.norm(local[..., :2], axis=2) - BODY_R, np.inf)
    waist_offset = np.linalg.norm(offset[:, waistband], axis=2).max()
    print(f"pinned share {(weights > 0).mean():.3f} (weight 1: {waistband.mean():.3f}); "
          f"hem offset max {hem_offset.max():.4f} m (during the step "
          f"{hem_offset[:15].max():.4f}, lag {-hem_lag[:15].min():.4f}); min clearance "
          f"{clearance.min():.4f} m; waistband offset max {waist_offset:.5f} m")
    # Still, the skirt keeps its shape (under 1 cm off); the step swings the hem by
    # centimetres, and it trails behind the body.
    assert hem_offset[:5].max() < 0.01 and hem_offset[:15].max() > 0.02, hem_offset
    assert hem_lag[:15].min() < -0.02, hem_lag
    assert clearance.min() > -(cloth.CLOTH_DISTANCE + cloth.BODY_THICKNESS), clearance.min()
    assert waist_offset < 0.01                                # the waistband follows


def test_cloth_menu_and_settings_are_the_garment_kinds(addon_module, clean_scene):
    """The operator's menu (of the installed extension) lists "As Reconstructed" (the
    default) and the kinds, and each kind's settings are what the cloth modifier gets."""
    rna = bpy.ops.d3human.prepare_cloth.get_rna_type().properties
    items = rna["preset"].enum_items
    assert rna["preset"].default == "AUTO" and items[0].identifier == "AUTO"
    assert [(i.identifier, i.name, i.description) for i in items[1:]] == \
        [(k.name, k.label, k.description) for k in GARMENT_KINDS.values()]
    assert rna["pin_width"].default == pytest.approx(cloth.DEFAULT_PIN_WIDTH)
    assert rna["tight"].default == pytest.approx(cloth.DEFAULT_HUG)
    collection = objects.ensure_collection("kinds")
    body = objects.mesh_object("body", *body_mesh(), collection)
    garment = objects.mesh_object("garment", *skirt_mesh(), collection)
    for kind in GARMENT_KINDS.values():
        settings = cloth.prepare_cloth(garment, body, preset=kind.name).settings
        got = (settings.mass, settings.tension_stiffness, settings.compression_stiffness,
               settings.shear_stiffness, settings.bending_stiffness, settings.air_damping,
               settings.quality)
        expected = kind.cloth
        assert got == pytest.approx((expected.mass, expected.tension, expected.compression,
                                     expected.shear, expected.bending, expected.air_damping,
                                     expected.quality)), kind.name
        assert settings.vertex_group_mass == cloth.PIN_GROUP
    with pytest.raises(InputError, match="unknown garment kind 'tshirt'"):
        cloth.prepare_cloth(garment, body, preset="tshirt")


def test_preview_pins_is_headless_safe(clean_scene):
    """In background mode the preview only makes the pin group active; no mode switch."""
    collection = objects.ensure_collection("preview")
    body = objects.mesh_object("body", *body_mesh(), collection)
    garment = objects.mesh_object("garment", *skirt_mesh(), collection)
    garment.vertex_groups.new(name="other")
    cloth.prepare_cloth(garment, body, preset="skirt", pin_width=0.03)
    narrow = cloth.read_pin_weights(garment)
    garment.vertex_groups.active_index = garment.vertex_groups["other"].index
    cloth.preview_pins(garment)
    assert garment.vertex_groups.active.name == cloth.PIN_GROUP
    assert garment.mode == 'OBJECT'
    cloth.prepare_cloth(garment, body, preset="skirt", pin_width=0.06)
    assert (cloth.read_pin_weights(garment) > 0).sum() > (narrow > 0).sum()


def hand_made_reconstruction(garment_count: int) -> list:
    """A one-bone rig, a body and `garment_count` skirts bound to it, marked with their roles
    like a built reconstruction; returns the garments."""
    from d3human_addon.scene.build import ROLE

    collection = objects.ensure_collection("reconstruction")
    rig = armature.build_armature("rig", ["root"], np.array([-1]), np.zeros((1, 3)),
                                  collection)
    body = objects.mesh_object("body", *body_mesh(), collection)
    garments = [objects.mesh_object(f"garment_{k}", *skirt_mesh(), collection)
                for k in range(garment_count)]
    rig[ROLE], body[ROLE] = "armature", "body"
    for obj in [body] + garments:
        objects.set_vertex_groups(obj, ["root"], np.ones((len(obj.data.vertices), 1)))
        armature.bind_to_armature(obj, rig)
    for obj in garments:
        obj[ROLE] = "garment"
    return garments


def test_operator_pins_every_garment_and_previews_headless(addon_module, clean_scene):
    """The operator on a (hand-made) reconstruction: each garment gets its cloth and pin
    group, the band width is the operator's, and the preview leaves background mode be."""
    garments = hand_made_reconstruction(2)
    bpy.context.view_layer.objects.active = garments[1]
    shares = []
    for width in (0.03, 0.06):
        assert bpy.ops.d3human.prepare_cloth(preset="skirt", pin_width=width,
                                             preview_pins=True) == {'FINISHED'}
        for obj in garments:
            assert [m.type for m in obj.modifiers] == ['ARMATURE', 'CLOTH']
            assert obj.vertex_groups.active.name == cloth.PIN_GROUP and obj.mode == 'OBJECT'
        shares.append([(cloth.read_pin_weights(obj) > 0).mean() for obj in garments])
    assert shares[0][0] == shares[0][1] and 0 < shares[0][0] < shares[1][0] < 0.25, shares


def test_operator_as_reconstructed_gives_each_piece_its_kind(addon_module, clean_scene):
    """'As Reconstructed' simulates each piece with the settings of the kind the build
    named; a garment the build did not name (a swapped one) gets the shirt's."""
    from d3human_addon.scene.build import GARMENT_KIND

    garments = hand_made_reconstruction(3)
    for obj, kind in zip(garments, ("skirt", "trousers", None)):
        if kind:
            obj[GARMENT_KIND] = kind
    bpy.context.view_layer.objects.active = garments[0]
    assert bpy.ops.d3human.prepare_cloth(preset="AUTO", preview_pins=False) == {'FINISHED'}
    masses = [obj.modifiers["Cloth"].settings.mass for obj in garments]
    expected = [GARMENT_KINDS[k].cloth.mass for k in ("skirt", "trousers", "shirt")]
    assert len(set(expected)) == 3 and masses == pytest.approx(expected), masses
