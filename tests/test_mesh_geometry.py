"""Mesh surface geometry: area-weighted sampling (on the surface, unit normals, seeded), the
zero-area check and the Chamfer distance."""

import numpy as np
import pytest

from sato_jax.data.procedural import generate
from sato_jax.mesh.geometry import chamfer_distance, has_area, sample_surface


def _two_triangles():
    # Triangle 0 in z=0 (area 0.5), triangle 1 in x=2 (area 1.5): expected share 1/4 vs 3/4.
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [2, 3, 0], [2, 0, 1]], np.float64)
    f = np.array([[0, 1, 2, -1], [3, 4, 5, -1]])
    return v, f


def test_points_are_area_weighted_on_their_triangle_with_its_unit_normal():
    v, f = _two_triangles()
    pts, normals = sample_surface(v, f, 40000, np.random.default_rng(0))
    on_first = np.isclose(pts[:, 2], 0.0) & (pts[:, 0] < 1.5)
    on_second = np.isclose(pts[:, 0], 2.0)
    assert np.all(on_first ^ on_second), "every point lies on exactly one of the triangles"
    assert abs(on_first.mean() - 0.25) < 0.01  # binomial sd ≈ 0.002
    first = pts[on_first]
    assert np.all(first[:, 0] >= 0) and np.all(first[:, 1] >= 0) and np.all(first.sum(1) <= 1 + 1e-12)
    np.testing.assert_allclose(normals[on_first], np.tile([0, 0, 1.0], (on_first.sum(), 1)))
    np.testing.assert_allclose(np.abs(normals[on_second]), np.tile([1.0, 0, 0], (on_second.sum(), 1)))


def test_points_come_in_random_face_order_not_sorted():
    v, f = _two_triangles()
    pts, _ = sample_surface(v, f, 1000, np.random.default_rng(1))
    on_second = np.isclose(pts[:, 0], 2.0)
    switches = int(np.count_nonzero(on_second[1:] != on_second[:-1]))
    assert switches > 200, "i.i.d. order switches triangles ~375 times in 1000 points; sorted order once"


def test_same_rng_seed_gives_the_same_points_and_normals():
    mesh = generate("gear", 0)
    a = sample_surface(mesh.vertices, mesh.faces, 500, np.random.default_rng(3))
    b = sample_surface(mesh.vertices, mesh.faces, 500, np.random.default_rng(3))
    c = sample_surface(mesh.vertices, mesh.faces, 500, np.random.default_rng(4))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.allclose(a[0], c[0])


def test_zero_area_mesh_gives_finite_points():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], np.float64)
    pts, normals = sample_surface(v, np.array([[0, 1, 2, -1]]), 10, np.random.default_rng(0))
    assert np.all(np.isfinite(pts)) and np.allclose(np.linalg.norm(normals, axis=1), 1)


def test_chamfer_distance_is_zero_on_itself_symmetric_and_grows_with_an_offset():
    rng = np.random.default_rng(0)
    a = rng.random((200, 3))
    b = rng.random((150, 3))
    assert chamfer_distance(a, a) == 0.0
    assert chamfer_distance(a, b) == pytest.approx(chamfer_distance(b, a))
    assert chamfer_distance(a, a + 0.01) < chamfer_distance(a, a + 0.1)
    with pytest.raises(ValueError, match=r"non-empty \(N, 3\)"):
        chamfer_distance(a, np.zeros((0, 3)))


def test_has_area_is_false_only_when_every_face_is_degenerate():
    v, f = _two_triangles()
    assert has_area(v, f)
    flat = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], np.float64)  # collinear corners
    assert not has_area(flat, np.array([[0, 1, 2, -1]]))
    assert has_area(np.concatenate([flat, v]), np.array([[0, 1, 2, -1], [3, 4, 5, -1]]))
