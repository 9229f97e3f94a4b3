"""A rigged, textured, animated avatar survives export and re-import, from the scene
functions, the operator's menu and `d3human export` alike; the engine presets keep every
frame of the motion and the detail in their engine's axes and units, with a bone weight
limit, and leave the user's scene as it was."""

import bpy
import numpy as np
import pytest

from d3human_addon import cli
from d3human_addon.core.export_formats import EXPORT_FORMATS, INFLUENCE_CHOICES, writer_of
from d3human_addon.core.io.ply import read_mesh
from d3human_addon.scene import armature, export, materials, objects
from tests.blender.conftest import make_gt_result
from tests.blender.test_scene_build import lbs
from tests.blender.test_scene_cloth import tube, turning_motion
from tests.blender.test_scene_rig import evaluated_world_verts
from tests.blender.test_scene_shape_keys import detailed  # noqa: F401 (a fixture)

FRAMES = 3
# Blender's importers, one per exporter, to read each format back (a new one needs one here).
IMPORTERS = {"gltf": lambda path: bpy.ops.import_scene.gltf(filepath=path),
             "fbx": lambda path: bpy.ops.import_scene.fbx(filepath=path),
             "alembic": lambda path: bpy.ops.wm.alembic_import(filepath=path)}


def build_avatar(tmp_path, frames=5):
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 0, frames - 1
    collection = objects.ensure_collection("avatar")
    names, parents = ["root", "upper"], np.array([-1, 0])
    joints = np.array([[0, 0, 0.0], [0, 0, 0.5]])
    rig = armature.build_armature("rig", names, parents, joints, collection)
    motion = np.repeat(turning_motion(frames), 2, axis=1)
    armature.animate_armature(rig, names, parents, motion)
    verts, faces = tube(0.15, 0.0, 1.0, segments=16, rings=6, capped=True)
    body = objects.mesh_object("body", verts, faces, collection)
    upper = np.clip(verts[:, 2:3] * 2 - 0.5, 0, 1)
    objects.set_vertex_groups(body, names, np.hstack([1 - upper, upper]))
    armature.bind_to_armature(body, rig)
    image = bpy.data.images.new("albedo", 8, 8)
    image.pixels.foreach_set(np.random.default_rng(0).random(8 * 8 * 4).astype(np.float32))
    image.filepath_raw = str(tmp_path / "albedo.png")
    image.file_format = 'PNG'
    image.save()
    uv = np.random.default_rng(1).random((len(faces) * 3, 2))
    materials.set_uvs(body, uv)
    materials.assign_material(body, materials.image_material("skin",
                                                             str(tmp_path / "albedo.png")))
    return rig, body


def test_select_only_selects_just_those_objects_in_its_view_layer(clean_scene):
    collection = objects.ensure_collection("picks")
    a, b, c = (objects.mesh_object(n, np.eye(3), [[0, 1, 2]], collection) for n in "abc")
    layer = clean_scene.view_layers[0]
    other = clean_scene.view_layers.new("other")
    for obj in (a, b):
        obj.select_set(True, view_layer=other)
    a.select_set(True, view_layer=layer)
    objects.select_only([c, b], layer)
    assert [o.name for o in layer.objects if o.select_get(view_layer=layer)] == ["b", "c"]
    assert layer.objects.active == c
    # Another view layer's selection is its own.
    assert [o.name for o in other.objects if o.select_get(view_layer=other)] == ["a", "b"]
    clean_scene.view_layers.remove(other)


def test_glb_and_fbx_round_trip(clean_scene, tmp_path):
    rig, body = build_avatar(tmp_path)
    glb, fbx = str(tmp_path / "avatar.glb"), str(tmp_path / "avatar.fbx")
    export.export_glb(glb, [rig, body])
    export.export_fbx(fbx, [rig, body])

    for path, importer in ((glb, bpy.ops.import_scene.gltf), (fbx, bpy.ops.import_scene.fbx)):
        before = set(bpy.data.objects)
        images_before = set(bpy.data.images)
        importer(filepath=path)
        new = [obj for obj in bpy.data.objects if obj not in before]
        rigs = [obj for obj in new if obj.type == 'ARMATURE']
        # (the glTF importer also adds a display shape for bones: skip unskinned meshes)
        meshes = [obj for obj in new if obj.type == 'MESH'
                  and any(m.type == 'ARMATURE' for m in obj.modifiers)]
        assert len(rigs) == 1 and len(meshes) == 1, path
        assert {b.name for b in rigs[0].data.bones} >= {"root", "upper"}, path
        assert len(meshes[0].data.vertices) >= len(body.data.vertices), path
        action = rigs[0].animation_data.action
        assert action is not None and action.frame_range[1] - action.frame_range[0] >= 4
        if path == glb:
            new_images = [img for img in bpy.data.images if img not in images_before]
            assert new_images and new_images[0].size[0] == 8, "texture travels in the .glb"


def test_alembic_export_writes_a_file(clean_scene, tmp_path):
    rig, body = build_avatar(tmp_path)
    path = tmp_path / "baked.abc"
    export.export_alembic(str(path), [body], 0, 4)
    assert path.exists() and path.stat().st_size > 1000


def test_export_menu_and_writers_are_the_format_table(addon_module):
    items = bpy.ops.d3human.export.get_rna_type().properties["format"].enum_items
    assert [(i.identifier, i.name, i.description) for i in items] == \
        [(f.name.upper(), f.label, f.description) for f in EXPORT_FORMATS.values()]
    assert set(export.WRITERS) == set(EXPORT_FORMATS)
    assert {writer_of(f) for f in EXPORT_FORMATS.values()} == set(IMPORTERS)
    limits = bpy.ops.d3human.export.get_rna_type().properties["max_influences"].enum_items
    assert [i.identifier for i in limits] == ["PRESET", *map(str, INFLUENCE_CHOICES)]


@pytest.fixture(scope="module")
def tiny_result(tmp_path_factory):
    return make_gt_result(tmp_path_factory.mktemp("export"), FRAMES)


@pytest.mark.parametrize("name", EXPORT_FORMATS)
def test_export_command_writes_each_format(tiny_result, tmp_path, name):
    fmt = EXPORT_FORMATS[name]
    out = tmp_path / f"avatar{fmt.extension}"
    assert cli.main(["export", str(tiny_result.path), "--format", name, "--out", str(out),
                     "--texture-size", "0"]) == 0
    assert [p.name for p in tmp_path.iterdir()] == [out.name]  # no temporary file left

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    IMPORTERS[writer_of(fmt)](str(out))
    # (deformed by the file's rig or cache: the glTF importer adds a bone display shape)
    meshes = [o for o in bpy.data.objects if o.type == 'MESH' and o.modifiers]
    rigs = [o for o in bpy.data.objects if o.type == 'ARMATURE']
    assert len(meshes) == 3, [o.name for o in meshes]  # the body, the shirt, the shorts
    if fmt.baked:
        assert not rigs
        assert sorted(len(o.data.vertices) for o in meshes) == sorted(
            [len(tiny_result.body_verts), *garment_sizes(tiny_result)])
    else:
        assert len(rigs) == 1 and {b.name for b in rigs[0].data.bones} >= set(
            tiny_result.bone_names)
    # The last frame, posed by the file's own rig or cache, is the ground-truth body.
    # Importers disagree on where frame 0 lands (FBX puts it at 1), so look well after the
    # end, where every format holds its last frame.
    bpy.context.scene.frame_set(FRAMES + 10)
    gt_body, _ = read_mesh(tiny_result.path / "frames" / f"body_{FRAMES - 1:06d}.ply")
    body = max(meshes, key=lambda o: len(o.data.vertices))
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(gt_body).query(evaluated_world_verts(body))
    # glTF keeps the 4 largest bone influences of a vertex: a few millimetres at most.
    assert np.median(distance) < 1e-4 and distance.max() < 5e-3, name


def garment_sizes(result):
    from d3human_addon.scene.build_job import garment_pieces

    labels = garment_pieces(result).labels
    return [len(np.unique(result.cloth_faces[labels == k])) for k in range(labels.max() + 1)]


# Engine presets. File coordinates = CONVENTIONS[name] @ Blender's (metres), written out
# here rather than taken from the exporters' axis code: Y up is (x, y, z) -> (x, z, -y);
# Unreal keeps Blender's Z up and writes centimetres.
Y_UP = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
CONVENTIONS = {"unity_fbx": Y_UP, "unreal_fbx": 100.0 * np.eye(3), "gltf_yup": Y_UP}
# The FBX files' own unit (UnitScaleFactor, in cm): Unity reads 100 as metres, scale 1.
FBX_UNITS = {"unity_fbx": 100.0, "unreal_fbx": 1.0}
PRESETS = [name for name, fmt in EXPORT_FORMATS.items() if fmt.preset is not None]


def test_the_presets_are_the_conventions():
    assert set(PRESETS) == set(CONVENTIONS)
    for name in PRESETS:
        preset = EXPORT_FORMATS[name].preset
        assert preset.max_influences in INFLUENCE_CHOICES, name
        assert (writer_of(EXPORT_FORMATS[name]) == "fbx") == (name in FBX_UNITS), name
    assert [EXPORT_FORMATS[n].preset.max_influences for n in CONVENTIONS] == [4, 8, 4]


def limited(weights, count=None):
    """The `count` largest (None: all) weights of every row of (V, J) `weights`, summing
    to 1, as Blender's armature deform divides by the sum."""
    rows = np.arange(len(weights))[:, None]
    keep = np.argsort(-weights, axis=1, kind="stable")[:, :count]
    out = np.zeros_like(weights)
    out[rows, keep] = weights[rows, keep]
    return out / np.maximum(out.sum(axis=1, keepdims=True), 1e-12)


def key_co(block):
    co = np.empty(len(block.data) * 3, np.float64)
    block.data.foreach_get("co", co)
    return co.reshape(-1, 3)


def skinned_frames(obj, rig, bone_names, transforms, count=None):
    """World positions of `obj` at each frame by our LBS: the frame's detail shape key,
    placed by the object's transform and taken back to canonical space (the rig's rest
    stands on the floor), skinned with its weights (limited to `count`) by the body
    model's transforms (N, J, 4, 4) of `bone_names`."""
    weights = limited(objects.read_vertex_groups(obj, bone_names), count)
    world = np.array(obj.matrix_world)
    canonical = world[:3, 3] - armature.rest_shift(rig)
    keys = obj.data.shape_keys.key_blocks
    return [lbs(key_co(keys[f"detail_{k:04d}"]) @ world[:3, :3].T + canonical, weights, T)
            for k, T in enumerate(transforms)]


def scene_state(parts):
    """Everything an export must leave as it was: the data, the user's objects and their
    weights, names and transforms, the rig's rest and pose, the frame, the selection."""
    scene, view_layer = bpy.context.scene, bpy.context.view_layer
    rig = parts["armature"]
    meshes = [parts["body"], *parts["garments"]]
    state = {kind: sorted(block.name for block in getattr(bpy.data, kind))
             for kind in ("objects", "meshes", "shape_keys", "collections", "actions")}
    state["meshes_detail"] = [
        (o.name, o.data.name, o.parent.name, [g.name for g in o.vertex_groups],
         [b.name for b in o.data.shape_keys.key_blocks], np.array(o.matrix_world).tolist(),
         objects.read_vertex_groups(o, list(rig.data.bones.keys())).tobytes())
        for o in meshes]
    state["rig"] = (np.array(rig.matrix_world).tolist(),
                    [tuple(b.head_local) for b in rig.data.bones],
                    [np.array(b.matrix).tolist() for b in rig.pose.bones])
    state["frame"] = scene.frame_current
    state["selection"] = (sorted(o.name for o in view_layer.objects if o.select_get()),
                          view_layer.objects.active.name)
    return state


def fbx_unit(path):
    """The UnitScaleFactor an FBX file declares (how many centimetres one unit is)."""
    from io_scene_fbx import parse_fbx
    from io_scene_fbx.import_fbx import elem_find_first, elem_props_get_number

    root, _ = parse_fbx.parse(str(path))
    settings = elem_find_first(elem_find_first(root, b"GlobalSettings"), b"Properties70")
    return elem_props_get_number(settings, b"UnitScaleFactor", 1.0)


def imported_skinned(path, fps, raw):
    """The skinned meshes (by mesh name) and the rig of a file read into an empty scene
    at `fps` (the glTF importer times keys by the scene's). raw: read the FBX as written
    (no axis or unit conversion), in the file's own space."""
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    bpy.context.scene.render.fps = fps
    if path.suffix == ".glb":
        bpy.ops.import_scene.gltf(filepath=str(path))
    elif raw:
        bpy.ops.import_scene.fbx(filepath=str(path), use_manual_orientation=True,
                                 axis_forward='Y', axis_up='Z', anim_offset=0,
                                 global_scale=100.0 / fbx_unit(path))
    else:
        bpy.ops.import_scene.fbx(filepath=str(path), anim_offset=0)
    (rig,) = [o for o in bpy.data.objects if o.type == 'ARMATURE']
    meshes = {o.data.name: o for o in bpy.data.objects if o.type == 'MESH'
              and any(m.type == 'ARMATURE' for m in o.modifiers)}
    return meshes, rig


def assert_frames_match(meshes, rest, expected, convention, tolerance, label):
    """Every vertex of every imported mesh within `tolerance` of the expected position, at
    every frame; vertices are matched by their rest position (glTF splits some)."""
    from scipy.spatial import cKDTree

    assert set(meshes) == set(expected), label
    matches = {}
    for name, obj in meshes.items():
        world = np.array(obj.matrix_world)
        co = key_co(obj.data.shape_keys.key_blocks[0]) @ world[:3, :3].T + world[:3, 3]
        distance, matches[name] = cKDTree(rest[name] @ convention.T).query(co)
        assert distance.max() < 1e-2 * tolerance, (label, name, distance.max())
    for frame in range(len(next(iter(expected.values())))):
        bpy.context.scene.frame_set(frame)
        for name, obj in meshes.items():
            want = expected[name][frame][matches[name]] @ convention.T
            error = np.linalg.norm(evaluated_world_verts(obj) - want, axis=1).max()
            assert error < tolerance, (label, name, frame, error)


@pytest.mark.parametrize("name", PRESETS)
def test_engine_preset_keeps_every_frame_in_the_engine_space(clean_scene, detailed, tmp_path,
                                                             name):
    from d3human_addon.scene.build import build_scene, reconstruction_parts

    fmt = EXPORT_FORMATS[name]
    limit = fmt.preset.max_influences
    built = build_scene(detailed, name="avatar", cache_dir=str(tmp_path / "cache"),
                        with_camera=False, texture_size=0)
    parts = reconstruction_parts(built.collection)
    meshes, rig = [parts["body"], *parts["garments"]], parts["armature"]
    assert np.allclose(np.array(rig.matrix_world), np.eye(4))  # our LBS is in its space
    bones = armature.deform_names(rig, detailed.bone_names)  # bone_transforms' columns
    # A garment nudged off the rig: the file gets it with its transform applied.
    parts["garments"][0].location = (0.02, -0.01, 0.015)
    clean_scene.frame_set(1)
    bpy.context.view_layer.objects.active = parts["garments"][0]
    # Our LBS is the scene, and the limit binds (the body model's weights reach 9 per vertex).
    for frame, want in enumerate(skinned_frames(parts["body"], rig, bones,
                                                detailed.bone_transforms)):
        clean_scene.frame_set(frame)
        assert np.abs(evaluated_world_verts(parts["body"]) - want).max() < 1e-4, frame
    clean_scene.frame_set(1)
    assert max((objects.read_vertex_groups(o, bones) > 0).sum(axis=1).max()
               for o in meshes) > limit
    expected = {o.data.name: skinned_frames(o, rig, bones, detailed.bone_transforms, limit)
                for o in meshes}
    rest = {o.data.name: key_co(o.data.shape_keys.key_blocks[0]) @ np.array(
        o.matrix_world)[:3, :3].T + np.array(o.matrix_world)[:3, 3] for o in meshes}
    names = sorted(o.name for o in meshes)
    before = scene_state(parts)

    path = tmp_path / f"avatar{fmt.extension}"
    export.export_reconstruction(parts, name, str(path))
    assert scene_state(parts) == before, "the export changed the user's scene"
    fps = clean_scene.render.fps

    imported, file_rig = imported_skinned(path, fps, raw=False)
    if path.suffix == ".fbx":
        assert sorted(o.name for o in imported.values()) == names  # the user's names
    for obj in imported.values():  # transforms applied: each mesh sits on the rig
        assert np.allclose(np.array(obj.matrix_world), np.array(file_rig.matrix_world),
                           atol=1e-6), obj.name
        weights = objects.read_vertex_groups(obj, bones)
        assert (weights > 0).sum(axis=1).max() <= limit, obj.name
        assert np.abs(weights.sum(axis=1) - 1).max() < 1e-5, obj.name
    # The importer undoes the file's declared space (glTF's is Y up in metres by
    # definition): the same world, frame by frame, motion and detail.
    assert_frames_match(imported, rest, expected, np.eye(3), 1e-3, name)
    if name in FBX_UNITS:
        assert fbx_unit(path) == FBX_UNITS[name]
        # Read as written: the numbers are the engine's axes and units.
        scale = np.linalg.norm(CONVENTIONS[name][:, 0])
        imported, file_rig = imported_skinned(path, fps, raw=True)
        assert np.allclose(np.array(file_rig.matrix_world)[:3, :3], CONVENTIONS[name],
                           atol=1e-6)
        assert_frames_match(imported, rest, expected, CONVENTIONS[name], 1e-3 * scale,
                            f"{name} as written")


def test_a_plain_format_takes_no_influence_limit(clean_scene, tmp_path):
    from d3human_addon.core.errors import InputError

    rig, body = build_avatar(tmp_path, frames=3)
    parts = {"armature": rig, "body": body, "garments": [], "camera": None}
    path = tmp_path / "avatar.glb"
    with pytest.raises(InputError, match="engine presets") as error:
        export.export_reconstruction(parts, "glb", str(path), max_influences=4)
    assert str(path) in str(error.value) and not path.exists()
    with pytest.raises(InputError, match="4 or 8"):
        export.export_reconstruction(parts, "unity_fbx", str(tmp_path / "a.fbx"),
                                     max_influences=6)


def test_export_operator_takes_the_preset_and_its_limit(addon_module, clean_scene, detailed,
                                                        tmp_path):
    from d3human_addon.scene.build import build_scene

    build_scene(detailed, name="op", cache_dir=str(tmp_path / "cache"), with_camera=False,
                texture_size=0)
    fps = clean_scene.render.fps
    for limit in ("PRESET", "8"):
        assert bpy.ops.d3human.export(filepath=str(tmp_path / limit), format="UNITY_FBX",
                                      max_influences=limit) == {'FINISHED'}
    counts = {}
    for limit in ("PRESET", "8"):  # the body model's weights reach 9 per vertex
        meshes, _ = imported_skinned(tmp_path / f"{limit}.fbx", fps, raw=False)
        counts[limit] = max((objects.read_vertex_groups(o, list(detailed.bone_names)) > 0)
                            .sum(axis=1).max() for o in meshes.values())
    assert counts == {"PRESET": 4, "8": 8}


def test_export_menu_shows_the_weight_limit_for_presets_only():
    from types import SimpleNamespace

    from d3human_addon.operators.result import D3HUMAN_OT_export

    for name, fmt in EXPORT_FORMATS.items():
        drawn = []
        layout = SimpleNamespace(prop=lambda owner, prop: drawn.append(prop))
        D3HUMAN_OT_export.draw(SimpleNamespace(layout=layout, format=name.upper()), None)
        assert drawn == ["format"] + (["max_influences"] if fmt.preset else []), name
