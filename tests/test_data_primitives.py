"""The building blocks of the built-in meshes: outward grids, winding flips, welded seams, islands."""

import numpy as np

from sato_jax.data.primitives import (
    assemble_pieces,
    flip_winding,
    mesh_from_pieces,
    quad_grid,
    ring_points,
    staircase,
    torus_grid,
    triangle_fan,
)


def _unit_square_grid(z=0.0):
    u, v = np.meshgrid(np.linspace(0, 1, 3), np.linspace(0, 1, 2))  # 2 rows of v, 3 columns of u
    return np.stack([u, v, np.full_like(u, z)], axis=-1)


def _face_normal(vertices, face):
    p = vertices[face[face >= 0]]
    return np.cross(p[1] - p[0], p[2] - p[0])


def test_quad_grid_faces_point_along_du_cross_dv_and_wrap_closes_the_ring():
    v, f = quad_grid(_unit_square_grid())
    assert v.shape == (6, 3) and f.shape == (2, 4) and f.dtype == np.int64
    assert all(_face_normal(v, face)[2] > 0 for face in f)  # du = +x, dv = +y → +z
    ring = np.stack([ring_points(np.ones(6), 0.0), ring_points(np.ones(6), 1.0)])
    _, wrapped = quad_grid(ring, wrap_u=True)
    assert len(wrapped) == 6 and set(wrapped.ravel()) == set(range(12))


def test_flip_winding_reverses_quads_and_triangles_and_is_an_involution():
    _, fan = triangle_fan(ring_points(np.ones(5), 0.0), np.zeros(3), upward=True)
    faces = np.concatenate([np.array([[0, 1, 2, 3]]), fan])
    flipped = flip_winding(faces)
    np.testing.assert_array_equal(flipped[0], [3, 2, 1, 0])
    np.testing.assert_array_equal(flipped[1:, :3], fan[:, 2::-1])
    assert np.all(flipped[1:, 3] == -1)
    np.testing.assert_array_equal(flip_winding(flipped), faces)


def test_assemble_pieces_welds_a_shared_seam_and_keeps_labels_per_face():
    left = quad_grid(_unit_square_grid())
    right_points = _unit_square_grid() + np.array([1.0, 0.0, 0.0])  # shares the column x = 1
    right = quad_grid(right_points)
    vertices, faces, labels = assemble_pieces([(*left, 0), (*right, 1)])
    assert len(vertices) == 6 + 6 - 2
    np.testing.assert_array_equal(labels, [0, 0, 1, 1])
    assert len(np.unique(faces[faces >= 0])) == len(vertices)


def test_mesh_from_pieces_splits_a_label_into_its_edge_connected_islands():
    apart = _unit_square_grid() + np.array([5.0, 0.0, 0.0])
    mesh = mesh_from_pieces([(*quad_grid(_unit_square_grid()), 0), (*quad_grid(apart), 0)])
    np.testing.assert_array_equal(mesh.face_island, [0, 0, 1, 1])  # one label, two disjoint pieces
    tri = mesh_from_pieces([(*quad_grid(_unit_square_grid()), 0)], quad=False)
    assert tri.faces.shape == (4, 4) and np.all(tri.faces[:, 3] == -1)


def test_staircase_spans_depth_along_x_and_rises_with_y_to_z_zero():
    vertices = assemble_pieces(staircase(4, 1, 0.5, 1))[0]
    np.testing.assert_allclose(vertices.min(0), [0.0, 0.0, -1.0])
    np.testing.assert_allclose(vertices.max(0), [0.5, 1.0, 0.0])
    top_at = lambda y: vertices[np.isclose(vertices[:, 1], y), 2].max()  # noqa: E731
    assert top_at(0.0) < top_at(0.5) < top_at(1.0) == 0.0


def test_torus_grid_face_k_lies_in_major_column_k_mod_n_major():
    v, f = torus_grid(8, 5, 0.5, 0.1)
    assert v.shape == (40, 3) and f.shape == (40, 4)
    angle = np.arctan2(*v[f].mean(axis=1)[:, 1::-1].T)  # face centre's angle about +z
    column = np.round(np.mod(angle - np.pi / 8, 2 * np.pi) / (2 * np.pi / 8)).astype(int) % 8
    np.testing.assert_array_equal(column, np.arange(40) % 8)
