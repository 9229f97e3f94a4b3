"""A shirt and shorts reconstructed as one connected surface come out of Build Scene as
two garment objects, each named and marked with its kind."""

import numpy as np
import pytest

from d3human_addon.core.geometry.regions import connected_components
from d3human_addon.core.io.ply import read_mesh, write_ply
from d3human_addon.core.io.result import load_result
from d3human_addon.scene.build import GARMENT_KIND, build_scene
from tests.blender.conftest import make_gt_result


def bridge(verts, faces, labels):
    """Two triangles joining the closest boundary edges of pieces 0 and 1, so the outfit
    is one connected mesh (as the hmSDF surface is)."""
    rims = []
    for piece in (0, 1):
        tris = faces[labels == piece]
        edges = tris[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        key = np.sort(edges, axis=1)
        _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        rims.append(edges[counts[inverse.ravel()] == 1])
    middle = [verts[r].mean(axis=1) for r in rims]
    gap = np.linalg.norm(middle[0][:, None] - middle[1][None], axis=-1)
    i, j = np.unravel_index(np.argmin(gap), gap.shape)
    (a, b), (c, d) = rims[0][i], rims[1][j]
    # Each rim edge is walked one way by its face; the bridge walks them the other way.
    return np.concatenate([faces, [[b, a, d], [a, c, d]]])


@pytest.fixture(scope="module")
def fused_outfit(tmp_path_factory):
    result = make_gt_result(tmp_path_factory.mktemp("fused"), 2)
    path = result.path / "template" / "cloth.ply"
    verts, faces = read_mesh(path)
    count, labels = connected_components(faces)
    assert count == 2  # the ground truth's shirt and shorts
    sizes = [len(np.unique(faces[labels == k])) for k in range(2)]  # vertices
    fused = bridge(verts, faces, labels)
    assert connected_components(fused)[0] == 1
    write_ply(path, verts, fused)
    return load_result(result.path), labels, sizes


def test_build_scene_cuts_a_connected_outfit_into_shirt_and_shorts(clean_scene,
                                                                    fused_outfit):
    result, truth, sizes = fused_outfit
    built = build_scene(result, texture_size=256, with_camera=False)
    kinds = sorted(obj[GARMENT_KIND] for obj in built.garments)
    assert kinds == ["shirt", "shorts"], kinds
    assert sorted(obj.name for obj in built.garments) == \
        ["reconstruction_shirt", "reconstruction_shorts"]
    # Each object holds about one ground-truth piece (the shirt's hem overlaps the
    # shorts' waistband, so a straight cut trades a band of vertices), the shirt above.
    objs = {obj[GARMENT_KIND]: obj for obj in built.garments}
    height = {kind: np.mean([v.co.z for v in obj.data.vertices]) for kind, obj in objs.items()}
    assert height["shirt"] > height["shorts"] + 0.2, height
    mean_z = [result.cloth_verts[np.unique(result.cloth_faces[:len(truth)][truth == k])][:, 2]
              .mean() for k in range(2)]
    shirt = int(np.argmax(mean_z))
    for kind, piece in (("shirt", shirt), ("shorts", 1 - shirt)):
        count = len(objs[kind].data.vertices)
        assert abs(count - sizes[piece]) < 0.3 * sizes[piece], (kind, count, sizes)


def body_texel_colours(obj):
    """(V, 3) RGB 0-255 of the built body's texture at each vertex (one of its corners)."""
    material = obj.data.materials[0]
    image = next(n for n in material.node_tree.nodes if n.type == 'TEX_IMAGE').image
    width, height = image.size
    pixels = np.empty(width * height * 4, np.float32)
    image.pixels.foreach_get(pixels)
    pixels = pixels.reshape(height, width, 4)  # Blender's rows run bottom to top
    mesh = obj.data
    uv = np.empty(len(mesh.loops) * 2, np.float32)
    mesh.uv_layers.active.data.foreach_get("uv", uv)
    corner_vertex = np.empty(len(mesh.loops), np.int64)
    mesh.loops.foreach_get("vertex_index", corner_vertex)
    uv = uv.reshape(-1, 2)
    colours = np.zeros((len(mesh.vertices), 3))
    col = np.clip((uv[:, 0] * width).astype(int), 0, width - 1)
    row = np.clip((uv[:, 1] * height).astype(int), 0, height - 1)
    colours[corner_vertex] = pixels[row, col, :3] * 255
    return colours


def test_the_body_under_the_shirt_takes_the_skin_colour_not_the_shirt(clean_scene,
                                                                     fused_outfit):
    """The body texture is baked from body pixels only and filled under the clothing from
    the visible skin: under the shirt it is near the arms' and legs' skin colour."""
    from scipy.spatial import cKDTree

    result, _, _ = fused_outfit
    built = build_scene(result, texture_size=256, with_camera=False)
    colours = body_texel_colours(built.body)
    near_cloth, _ = cKDTree(result.cloth_verts).query(result.body_verts)
    covered = near_cloth < 0.02
    bare = near_cloth > 0.12
    assert covered.sum() > 100 and bare.sum() > 100
    skin = np.median(colours[bare], axis=0)
    under = np.median(colours[covered], axis=0)
    garments = np.concatenate([body_texel_colours(obj) for obj in built.garments])
    cloth = np.median(garments, axis=0)
    assert np.linalg.norm(under - skin) < 30, (under, skin)
    assert np.linalg.norm(cloth - skin) > 2 * np.linalg.norm(under - skin), (cloth, skin)
