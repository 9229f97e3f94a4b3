"""Meshes, vertex groups and armature motion built from arrays deform exactly like LBS."""

import bpy
import numpy as np

from d3human_addon.scene import armature, objects


def random_rotation(rng) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def skeleton():
    names = ["root", "spine", "head", "arm_l", "arm_r"]
    parents = np.array([-1, 0, 1, 1, 1])
    joints = np.array([[0, 0, 1.0], [0, 0, 1.2], [0, 0, 1.6], [0.2, 0, 1.45],
                       [-0.2, 0, 1.45]])
    return names, parents, joints


def rigid_chain(rng, parents, joints, frames):
    """Canonical->posed transforms of a kinematic chain with random local rotations."""
    T = np.tile(np.eye(4), (frames, len(parents), 1, 1))
    for f in range(frames):
        for j, p in enumerate(parents):
            local = np.eye(4)
            local[:3, :3] = random_rotation(rng) if f else np.eye(3)
            to_joint, back = np.eye(4), np.eye(4)
            to_joint[:3, 3], back[:3, 3] = joints[j], -joints[j]
            world = to_joint @ local @ back
            if p < 0:
                world[:3, 3] += rng.normal(scale=0.3, size=3)
            T[f, j] = (T[f, p] if p >= 0 else np.eye(4)) @ world
    return T


def lbs(points, weights, T):
    blended = np.einsum("pj,jrc->prc", weights, T)
    return np.einsum("prc,pc->pr", blended[:, :3, :3], points) + blended[:, :3, 3]


def evaluated_world_verts(obj) -> np.ndarray:
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    world = np.array(evaluated.matrix_world)
    evaluated.to_mesh_clear()
    return co.reshape(-1, 3) @ world[:3, :3].T + world[:3, 3]


def test_vertex_groups_round_trip(clean_scene):
    rng = np.random.default_rng(0)
    verts = rng.normal(size=(200, 3))
    faces = np.array([[0, 1, 2]])
    weights = rng.dirichlet(np.ones(5) * 0.3, size=200)
    obj = objects.mesh_object("m", verts, faces, clean_scene.collection)
    names = [f"b{j}" for j in range(5)]
    objects.set_vertex_groups(obj, names, weights, prune_below=1e-3)
    back = objects.read_vertex_groups(obj, names)
    expected = np.where(weights >= 1e-3, weights, 0.0)
    assert np.abs(back - expected).max() < 1e-4


def test_mesh_object_keeps_vertices_and_faces(clean_scene):
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    obj = objects.mesh_object("tet", verts, faces, clean_scene.collection)
    mesh = obj.data
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    assert np.allclose(co.reshape(-1, 3), verts)
    loops = np.empty(len(mesh.loops), np.int32)
    mesh.loops.foreach_get("vertex_index", loops)
    assert np.array_equal(loops.reshape(-1, 3), faces)
    assert all(p.use_smooth for p in mesh.polygons)


def test_armature_motion_matches_lbs_at_every_frame(clean_scene):
    rng = np.random.default_rng(1)
    names, parents, joints = skeleton()
    frames = 4
    T = rigid_chain(rng, parents, joints, frames)
    verts = joints[rng.integers(0, 5, 300)] + rng.normal(scale=0.05, size=(300, 3))
    weights = rng.dirichlet(np.ones(5) * 0.5, size=300)
    collection = objects.ensure_collection("rig")
    rig = armature.build_armature("skeleton", names, parents, joints, collection)
    heads = np.array([np.array(rig.data.bones[n].head_local) for n in names])
    assert np.allclose(heads, joints, atol=1e-6)
    armature.animate_armature(rig, names, parents, T, first_frame=0)
    body = objects.mesh_object("body", verts, np.array([[0, 1, 2]]), collection)
    objects.set_vertex_groups(body, names, weights, prune_below=0.0)
    armature.bind_to_armature(body, rig)
    for frame in range(frames):
        clean_scene.frame_set(frame)
        posed = evaluated_world_verts(body)
        assert np.abs(posed - lbs(verts, weights, T[frame])).max() < 1e-4, frame


def test_mesh_cache_detail_is_skinned_by_the_armature(clean_scene, tmp_path):
    from d3human_addon.core.io.pc2 import write_pc2

    rng = np.random.default_rng(2)
    names, parents, joints = skeleton()
    frames = 3
    T = rigid_chain(rng, parents, joints, frames)
    verts = joints[rng.integers(0, 5, 100)] + rng.normal(scale=0.05, size=(100, 3))
    offsets = rng.normal(scale=0.01, size=(frames, 100, 3))
    weights = rng.dirichlet(np.ones(5), size=100)
    collection = objects.ensure_collection("rig")
    rig = armature.build_armature("skeleton", names, parents, joints, collection)
    armature.animate_armature(rig, names, parents, T)
    body = objects.mesh_object("body", verts, np.array([[0, 1, 2]]), collection)
    objects.set_vertex_groups(body, names, weights, prune_below=0.0)
    armature.bind_to_armature(body, rig)
    pc2 = tmp_path / "body.pc2"
    write_pc2(pc2, verts[None] + offsets)
    objects.add_mesh_cache(body, str(pc2))
    assert [m.type for m in body.modifiers] == ['MESH_CACHE', 'ARMATURE']
    for frame in range(frames):
        clean_scene.frame_set(frame)
        expected = lbs(verts + offsets[frame], weights, T[frame])
        assert np.abs(evaluated_world_verts(body) - expected).max() < 1e-4, frame


def test_a_shifted_renamed_armature_poses_like_the_body_model(clean_scene):
    """An armature whose rest pose is moved (REST_SHIFT) and whose bones are renamed
    (BONE_NAMES) takes the body model's names and canonical transforms and poses the
    moved rest mesh exactly where LBS puts the canonical one."""
    rng = np.random.default_rng(3)
    names, parents, joints = skeleton()
    frames, shift = 3, np.array([0.0, 0.0, 0.8])
    T = rigid_chain(rng, parents, joints, frames)
    verts = joints[rng.integers(0, 5, 200)] + rng.normal(scale=0.05, size=(200, 3))
    weights = rng.dirichlet(np.ones(5) * 0.5, size=200)
    renamed = [f"engine_{n}" for n in names]
    collection = objects.ensure_collection("rig")
    rig = armature.build_armature("moved", renamed, parents, joints + shift, collection)
    rig[armature.BONE_NAMES], rig[armature.REST_SHIFT] = renamed, list(shift)
    assert armature.deform_names(rig, names) == renamed
    assert np.allclose(armature.rest_matrices(rig, names)[:, :3, 3], joints, atol=1e-6)
    armature.animate_armature(rig, names, parents, T)
    body = objects.mesh_object("body", verts + shift, np.array([[0, 1, 2]]), collection)
    objects.set_vertex_groups(body, renamed, weights, prune_below=0.0)
    armature.bind_to_armature(body, rig)
    for frame in range(frames):
        clean_scene.frame_set(frame)
        assert np.abs(evaluated_world_verts(body) - lbs(verts, weights, T[frame])).max() \
            < 1e-4, frame
