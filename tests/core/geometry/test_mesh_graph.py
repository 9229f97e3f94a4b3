"""The edge graph of a mesh: unique edges, adjacency, uniform Laplacian, harmonic fill."""

import numpy as np
import trimesh

from d3human_addon.core.geometry import mesh_graph


def test_unique_edges_match_trimesh_and_count_faces():
    m = trimesh.creation.icosphere(subdivisions=1)
    faces = m.faces.astype(np.int64)
    edges, count = mesh_graph.unique_edges(faces)
    expected = np.unique(np.sort(m.edges_unique, axis=1), axis=0)
    assert edges.dtype == np.int64 and np.array_equal(edges, expected)
    assert (count == 2).all()
    edges, count = mesh_graph.unique_edges(faces[1:])  # an open mesh: its hole's rim
    assert sorted(edges[count == 1].ravel().tolist()) == sorted(np.repeat(faces[0], 2).tolist())
    edges, count = mesh_graph.unique_edges(np.zeros((0, 3), np.int64))
    assert edges.shape == (0, 2) and count.shape == (0,)


def test_uniform_laplacian_is_degree_minus_adjacency():
    # Two triangles sharing edge 1-2, one degenerate face (3, 3, 0) and an unused vertex 4.
    faces = np.array([[0, 1, 2], [2, 1, 3], [3, 3, 0]])
    lap = mesh_graph.uniform_laplacian(faces, 5).toarray()
    expected = np.array([[3, -1, -1, -1, 0], [-1, 3, -1, -1, 0], [-1, -1, 3, -1, 0],
                         [-1, -1, -1, 3, 0], [0, 0, 0, 0, 0]], float)
    assert np.array_equal(lap, expected)
    adjacency = mesh_graph.vertex_adjacency(faces, 5).toarray()
    assert np.array_equal(adjacency, np.diag(np.diag(expected)) - expected)
    # Repeated edges and loops count once and not at all.
    edges = np.array([[0, 1], [1, 0], [0, 1], [2, 2], [1, 2]])
    assert np.array_equal(mesh_graph.edge_laplacian(edges, 3).toarray(),
                          [[1, -1, 0], [-1, 2, -1], [0, -1, 1]])


def test_harmonic_fill_interpolates_along_a_path_and_keeps_known_values():
    # A strip of triangles: vertices 0..5 along x (two rows); the ends are known.
    faces = np.array([[0, 1, 3], [1, 4, 3], [1, 2, 4], [2, 5, 4]])
    values = np.array([[0.0], [7], [9], [0], [7], [9]])
    known = np.array([True, False, True, True, False, True])
    got = mesh_graph.harmonic_fill(values, known, faces)
    assert np.allclose(got[known], values[known])
    # Each unknown value is the mean of its neighbours: x1 = (0 + 0 + 9 + x4) / 4 and
    # x4 = (0 + 9 + 9 + x1) / 4.
    assert np.allclose(got[[1, 4], 0], [3.6, 5.4], atol=1e-4)
    # A part with no known vertex takes the mean of the known values.
    faces = np.concatenate([faces, [[6, 7, 8]]])
    got = mesh_graph.harmonic_fill(np.r_[values, [[1.0], [2], [3]]],
                                   np.r_[known, [False] * 3], faces)
    assert np.allclose(got[6:, 0], 4.5, atol=1e-4)
    assert np.array_equal(mesh_graph.harmonic_fill(values, np.zeros(6, bool), faces[:4]),
                          np.zeros((6, 1)))
