"""Cloth set-up bakes headless without penetrating the body or exploding."""

import math

import bpy
import numpy as np
import pytest

from d3human_addon.core.errors import InputError
from d3human_addon.core.garment_kinds import GARMENT_KINDS
from d3human_addon.scene import armature, cloth, objects


def tube(radius, z0, z1, segments=48, rings=24, capped=False):
    """A cylinder around the Z axis: open tube, or closed with fan caps."""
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
    """One bone at the origin turning about Z and rising 2 cm over the frames."""
    T = np.tile(np.eye(4), (frames, 1, 1, 1))
    for f in range(frames):
        angle = math.radians(3.0 * f)
        T[f, 0, :3, :3] = [[math.cos(angle), -math.sin(angle), 0],
                           [math.sin(angle), math.cos(angle), 0], [0, 0, 1]]
        T[f, 0, 2, 3] = 0.002 * f
    return T


def test_cloth_bakes_ten_frames_without_penetration(clean_scene):
    frames = 11
    scene = clean_scene
    scene.frame_start, scene.frame_end = 0, frames - 1
    collection = objects.ensure_collection("cloth-test")
    rig = armature.build_armature("rig", ["root"], np.array([-1]), np.zeros((1, 3)),
                                  collection)
    armature.animate_armature(rig, ["root"], np.array([-1]), turning_motion(frames))
    body_v, body_f = tube(0.15, 0.0, 1.0, capped=True)
    cloth_v, cloth_f = tube(0.18, 0.3, 0.9)
    body = objects.mesh_object("body", body_v, body_f, collection)
    garment = objects.mesh_object("garment", cloth_v, cloth_f, collection)
    for obj, count in ((body, len(body_v)), (garment, len(cloth_v))):
        objects.set_vertex_groups(obj, ["root"], np.ones((count, 1)))
        armature.bind_to_armature(obj, rig)
    modifier = cloth.prepare_cloth(garment, body, preset="shirt", tight=0.01, loose=0.05)
    assert [m.type for m in garment.modifiers] == ['ARMATURE', 'CLOTH']
    assert [m.type for m in body.modifiers] == ['ARMATURE', 'COLLISION']
    assert modifier.point_cache.frame_end == frames - 1

    previous = None
    for frame in range(frames):
        scene.frame_set(frame)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        evaluated = garment.evaluated_get(depsgraph)
        co = np.empty(len(evaluated.data.vertices) * 3)
        evaluated.data.vertices.foreach_get("co", co)
        co = co.reshape(-1, 3)
        world = np.array(evaluated.matrix_world)
        co = co @ world[:3, :3].T + world[:3, 3]
        assert np.isfinite(co).all()
        radial = np.linalg.norm(co[:, :2], axis=1)
        inside_height = (co[:, 2] > 0.002 * frame) & (co[:, 2] < 1.0 + 0.002 * frame)
        assert (radial[inside_height] > 0.15 - 0.002).all(), frame
        if previous is not None:
            assert np.linalg.norm(co - previous, axis=1).max() < 0.05, frame
        previous = co
    # The loose tube fell or swung: the cloth really simulated, it did not just follow.
    last = turning_motion(frames)[-1, 0]
    skinned = cloth_v @ last[:3, :3].T + last[:3, 3]
    assert np.linalg.norm(previous - skinned, axis=1).max() > 0.002


def test_cloth_menu_and_settings_are_the_garment_kinds(addon_module, clean_scene):
    """The operator's menu (of the installed extension) lists the kinds, and each kind's
    settings are what the cloth modifier gets."""
    items = bpy.ops.d3human.prepare_cloth.get_rna_type().properties["preset"].enum_items
    assert [(i.identifier, i.name, i.description) for i in items] == \
        [(k.name, k.label, k.description) for k in GARMENT_KINDS.values()]
    collection = objects.ensure_collection("kinds")
    body = objects.mesh_object("body", *tube(0.15, 0.0, 1.0, 16, 4, capped=True), collection)
    garment = objects.mesh_object("garment", *tube(0.18, 0.3, 0.9, 16, 4), collection)
    for kind in GARMENT_KINDS.values():
        settings = cloth.prepare_cloth(garment, body, preset=kind.name).settings
        got = (settings.mass, settings.tension_stiffness, settings.compression_stiffness,
               settings.shear_stiffness, settings.bending_stiffness, settings.air_damping,
               settings.quality)
        expected = kind.cloth
        assert got == pytest.approx((expected.mass, expected.tension, expected.compression,
                                     expected.shear, expected.bending, expected.air_damping,
                                     expected.quality)), kind.name
    with pytest.raises(InputError, match="unknown garment kind 'tshirt'"):
        cloth.prepare_cloth(garment, body, preset="tshirt")
