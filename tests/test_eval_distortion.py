"""UV distortion: ideal values for isometries, analytic singular values for a shear, medians."""

import numpy as np
import pytest
from conftest import write_two_island_obj

from sato_jax.eval.distortion import (
    artist_uv_distortion,
    jacobians,
    singular_values_2x2,
    uv_distortion,
    weighted_median,
)


def _flat_grid(n: int = 6):
    """(V, 2) planar coordinates of an n x n grid and its (T, 3) triangles."""
    g = np.linspace(0.0, 1.0, n + 1)
    x, y = np.meshgrid(g, g, indexing="ij")
    pts = np.stack([x.ravel(), y.ravel()], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return pts, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def _embed(pts2d: np.ndarray, seed: int = 0) -> np.ndarray:
    """Place planar points rigidly somewhere in 3-D (random rotation and translation)."""
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return np.c_[pts2d, np.zeros(len(pts2d))] @ q.T + np.array([0.3, -1.0, 2.0])


def test_isometric_flat_chart_has_ideal_distortion():
    pts, tris = _flat_grid()
    got = uv_distortion(_embed(pts), tris, pts, tris)
    assert got.l2_stretch == pytest.approx(1.0, abs=1e-12)
    assert got.area_distortion == pytest.approx(0.0, abs=1e-12)
    assert got.angle_distortion == pytest.approx(1.0, abs=1e-12)
    assert got.sym_dirichlet == pytest.approx(4.0, abs=1e-12)
    assert (got.degenerate_3d, got.degenerate_uv, got.flipped) == (0, 0, 0)


def test_per_island_normalization_removes_each_islands_uv_scale():
    pts, tris = _flat_grid(4)
    rot = np.array([[0.0, -1.0], [1.0, 0.0]])
    # Two copies of the chart: one with UVs scaled by 7, one rotated and scaled by 0.01.
    uvs = np.concatenate([pts * 7.0, (pts @ rot.T) * 0.01])
    vertices = np.concatenate([_embed(pts, 1), _embed(pts, 2)])
    triangles = np.concatenate([tris, tris + len(pts)])
    island = np.repeat([0, 1], len(tris))
    got = uv_distortion(vertices, triangles, uvs, triangles, island)
    assert got.l2_stretch == pytest.approx(1.0, abs=1e-9)
    assert got.area_distortion == pytest.approx(0.0, abs=1e-9)
    # Without island ids one global scale cannot fit both copies.
    merged = uv_distortion(vertices, triangles, uvs, triangles)
    assert merged.area_distortion > 0.5


@pytest.mark.parametrize("k", [0.25, 1.0, 3.0])
def test_sheared_chart_has_the_analytic_singular_values(k):
    pts, tris = _flat_grid()
    shear = np.array([[1.0, k], [0.0, 1.0]])  # u = x + k y, v = y; det 1, so area is preserved
    # Rigid embedding: J = shear @ R for an orthogonal R per triangle, so J has the shear's singular values.
    s1, s2 = singular_values_2x2(jacobians(_embed(pts)[tris], (pts @ shear.T)[tris]))
    root = np.sqrt(k * k + 4.0)
    want1, want2 = np.sqrt((2 + k * k + k * root) / 2), np.sqrt((2 + k * k - k * root) / 2)
    np.testing.assert_allclose(s1, want1, rtol=1e-10)
    np.testing.assert_allclose(s2, want2, rtol=1e-10)
    got = uv_distortion(_embed(pts), tris, pts @ shear.T, tris)
    assert got.l2_stretch == pytest.approx(np.sqrt((want1**2 + want2**2) / 2), rel=1e-10)
    assert got.area_distortion == pytest.approx(0.0, abs=1e-10)
    assert got.angle_distortion == pytest.approx(want1 / want2, rel=1e-10)
    assert got.sym_dirichlet == pytest.approx(want1**2 + want2**2 + want1**-2 + want2**-2, rel=1e-10)


def test_singular_values_2x2_match_numpy_svd():
    jac = np.random.default_rng(5).normal(size=(200, 2, 2))
    s1, s2 = singular_values_2x2(jac)
    want = np.linalg.svd(jac, compute_uv=False)
    np.testing.assert_allclose(np.stack([s1, s2], 1), want, rtol=1e-9, atol=1e-12)


def test_weighted_median_follows_the_weights():
    values = np.array([3.0, 1.0, 2.0])
    assert weighted_median(values, np.array([10.0, 1.0, 1.0])) == 3.0
    assert weighted_median(values, np.array([1.0, 10.0, 1.0])) == 1.0
    assert weighted_median(values, np.array([1.0, 1.0, 1.0])) == 2.0
    with pytest.raises(ValueError, match="positive weight"):
        weighted_median(values, np.zeros(3))


def test_degenerate_triangles_are_counted_not_averaged():
    pts, tris = _flat_grid(2)
    vertices = np.concatenate([_embed(pts), [[0.0, 0.0, 0.0]] * 3])
    uvs = np.concatenate([pts, [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])
    n = len(pts)
    triangles = np.concatenate([tris, [[n, n + 1, n + 2]]])  # zero 3-D area, non-zero UV area
    got = uv_distortion(vertices, triangles, uvs, triangles)
    assert got.degenerate_3d == 1
    assert got.l2_stretch == pytest.approx(1.0, abs=1e-12)
    # A triangle collapsed to a UV segment has s2 = 0 and is reported.
    flat_uv = uvs.copy()
    flat_uv[tris[0]] = [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]]
    assert uv_distortion(_embed(pts), tris, flat_uv[:n], tris).degenerate_uv >= 1


def test_mismatched_shapes_raise_naming_the_arrays():
    pts, tris = _flat_grid(2)
    with pytest.raises(ValueError, match="uv_triangles"):
        uv_distortion(_embed(pts), tris, pts, tris[:-1])
    with pytest.raises(ValueError, match="triangle_island"):
        uv_distortion(_embed(pts), tris, pts, tris, np.zeros(2))


def test_non_finite_inputs_and_indices_out_of_range_raise_naming_them():
    # A NaN texture coordinate used to score as ideal: its island's UV area was NaN (left unscaled)
    # and the NaN triangles sorted last in the weighted median.
    pts, tris = _flat_grid(3)
    nan_uv = pts.copy()
    nan_uv[5] = np.nan
    with pytest.raises(ValueError, match=r"texture coordinates: 1 of 16 are NaN or inf"):
        uv_distortion(_embed(pts), tris, nan_uv, tris)
    nan_vertices = _embed(pts)
    nan_vertices[0, 2] = np.inf
    with pytest.raises(ValueError, match="vertex positions: 1 of 16"):
        uv_distortion(nan_vertices, tris, pts, tris)
    for bad in (len(pts), -1):  # past the end; and negative, which NumPy would wrap round silently
        wrong = tris.copy()
        wrong[0, 2] = bad
        with pytest.raises(ValueError, match="triangles index out of range"):
            uv_distortion(_embed(pts), wrong, pts, tris)
        with pytest.raises(ValueError, match="uv_triangles index out of range"):
            uv_distortion(_embed(pts), tris, pts, wrong)


def test_mirrored_chart_is_not_flipped_but_a_folded_triangle_is():
    pts, tris = _flat_grid(3)
    mirrored = pts * np.array([-1.0, 1.0])
    got = uv_distortion(_embed(pts), tris, mirrored, tris)
    assert got.flipped == 0 and got.angle_distortion == pytest.approx(1.0)
    folded = pts.copy()
    folded[5] = [2.0 / 3.0 + 0.5, 1.0 / 3.0]  # push an interior vertex across its neighbours
    assert uv_distortion(_embed(pts), tris, folded, tris).flipped >= 1


@pytest.mark.parametrize("k", [0.0, 0.5])
def test_artist_uv_distortion_matches_the_analytic_shear(tmp_path, k):
    got = artist_uv_distortion(write_two_island_obj(tmp_path / "m.obj", k))
    root = np.sqrt(k * k + 4)
    s1, s2 = np.sqrt((2 + k * k + k * root) / 2), np.sqrt((2 + k * k - k * root) / 2)
    assert got.angle_distortion == pytest.approx(s1 / s2)
    assert got.area_distortion == pytest.approx(0.0, abs=1e-12)


def test_spot_artist_uvs_have_plausible_distortion(shared_meshes_dir):
    got = artist_uv_distortion(shared_meshes_dir / "spot_triangulated.obj")
    assert 0.8 < got.l2_stretch < 1.2 and 1.0 < got.angle_distortion < 2.0 and got.sym_dirichlet > 4.0
