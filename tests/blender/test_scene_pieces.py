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
