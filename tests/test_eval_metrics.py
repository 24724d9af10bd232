"""Geometry metrics: brute-force agreement, self-comparison, analytic sphere/plane distances."""

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from sato_jax.eval.metrics import f1_from_points, mesh_metrics, normalize_to_unit_box, point_cloud_metrics
from sato_jax.mesh import Mesh


def _mesh(vertices, triangles) -> Mesh:
    faces = np.full((len(triangles), 4), -1, dtype=np.int64)
    faces[:, :3] = triangles
    return Mesh(np.asarray(vertices, dtype=np.float64), faces)


def _sphere(radius: float, subdivisions: int = 4) -> Mesh:
    ico = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return _mesh(ico.vertices, ico.faces)


def _square(z: float, n: int = 8) -> Mesh:
    """Unit square [0, 1]^2 at height z, as 2 n^2 triangles."""
    g = np.linspace(0.0, 1.0, n + 1)
    x, y = np.meshgrid(g, g, indexing="ij")
    v = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return _mesh(v, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]))


def _brute_force(p, pn, g, gn, tau):
    dist = np.linalg.norm(p[:, None, :] - g[None, :, :], axis=2)
    d_pg, d_gp = dist.min(axis=1), dist.min(axis=0)
    nn_pg, nn_gp = dist.argmin(axis=1), dist.argmin(axis=0)
    prec, rec = np.mean(d_pg < tau), np.mean(d_gp < tau)
    return {
        "cd": (d_pg.mean() + d_gp.mean()) / 2,
        "hd": max(d_pg.max(), d_gp.max()),
        "f1": 0.0 if prec + rec == 0 else 2 * prec * rec / (prec + rec),
        "nc": (np.abs((pn * gn[nn_pg]).sum(1)).mean() + np.abs((gn * pn[nn_gp]).sum(1)).mean()) / 2,
    }


def _random_oriented(rng, n):
    pts = rng.random((n, 3))
    nrm = rng.normal(size=(n, 3))
    return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n_pred=st.integers(1, 120), n_gt=st.integers(1, 120))
def test_point_cloud_metrics_agree_with_brute_force_search(seed, n_pred, n_gt):
    rng = np.random.default_rng(seed)
    p, pn = _random_oriented(rng, n_pred)
    g, gn = _random_oriented(rng, n_gt)
    tau = 0.15
    got = point_cloud_metrics(p, pn, g, gn, threshold=tau).as_dict()
    want = _brute_force(p, pn, g, gn, tau)
    for key, value in want.items():
        assert got[key] == pytest.approx(value, abs=1e-12), key


def test_mesh_against_itself_with_same_samples_is_perfect():
    sphere = _sphere(0.7, subdivisions=3)
    got = mesh_metrics(sphere, sphere, num_points=5000, seed=3, same_samples=True)
    assert (got.cd, got.hd, got.f1, got.nc) == (0.0, 0.0, 1.0, pytest.approx(1.0, abs=1e-12))


def test_metrics_are_deterministic_for_a_seed_and_change_with_it():
    a, b = _sphere(0.5, 3), _square(0.0)
    first = mesh_metrics(a, b, num_points=3000, seed=11)
    assert mesh_metrics(a, b, num_points=3000, seed=11) == first
    assert mesh_metrics(a, b, num_points=3000, seed=12) != first


def test_independent_samples_on_spot_give_the_sampling_floor(shared_meshes_dir):
    tm = trimesh.load(shared_meshes_dir / "spot_triangulated.obj", process=False, force="mesh")
    spot = _mesh(tm.vertices, tm.faces)
    got = mesh_metrics(spot, spot, num_points=100_000, seed=0)
    # Independent 100K-point samples of one surface are not identical: CD ~0.0022, F1 ~0.77.
    assert 0.0015 < got.cd < 0.003
    assert 0.70 < got.f1 < 0.83
    assert got.nc > 0.99
    assert 0.0 < got.hd < 0.02


def test_concentric_spheres_give_the_radius_gap():
    inner, outer = _sphere(0.45, 5), _sphere(0.5, 5)
    got = mesh_metrics(inner, outer, num_points=20_000, seed=0, normalize=False)
    # Every nearest neighbour lies (almost) radially across the 0.05 gap.
    assert got.cd == pytest.approx(0.05, rel=0.02)
    # HD adds the largest lateral gap between samples on top of the radial one.
    assert 0.049 < got.hd < 0.06
    assert got.f1 == 0.0
    assert got.nc > 0.99


@pytest.mark.parametrize("offset", [0.0, 0.002, 0.3])
def test_bounded_f1_equals_the_f1_of_the_full_nearest_neighbour_search(offset):
    rng = np.random.default_rng(1)
    pred, gt = rng.random((3000, 3)), rng.random((2000, 3)) * 0.5 + offset
    normals = np.tile([0.0, 0.0, 1.0], (3000, 1))
    full = point_cloud_metrics(pred, normals, gt, normals[:2000], threshold=0.05)
    assert f1_from_points(pred, gt, threshold=0.05) == (full.f1, full.precision, full.recall)


def test_f1_points_draw_f1_from_denser_samples_and_keep_cd_from_num_points():
    a, b = _sphere(1.0), _sphere(1.02)
    split = mesh_metrics(a, b, num_points=2000, seed=4, f1_points=20000)
    coarse, dense = mesh_metrics(a, b, num_points=2000, seed=4), mesh_metrics(a, b, num_points=20000, seed=5)
    assert (split.cd, split.hd, split.nc) == (coarse.cd, coarse.hd, coarse.nc)
    assert (split.f1, split.precision, split.recall) == (dense.f1, dense.precision, dense.recall)
    assert split.f1 != coarse.f1


def test_translated_plane_copy_chamfer_grows_with_the_offset():
    base = _square(0.0)
    cds = [
        mesh_metrics(base, _square(d), num_points=20_000, seed=1, normalize=False).cd
        for d in (0.01, 0.02, 0.04)
    ]
    for cd, d in zip(cds, (0.01, 0.02, 0.04)):
        assert cd == pytest.approx(d, rel=0.1)
    assert cds[0] < cds[1] < cds[2]


def test_normalization_removes_translation_and_scale():
    base = _sphere(0.5, 3)
    moved = Mesh(base.vertices * 3.0 + np.array([5.0, -2.0, 1.0]), base.faces)
    got = mesh_metrics(base, moved, num_points=5000, seed=4, same_samples=True)
    assert got.cd < 1e-12 and got.f1 == 1.0


def test_normalize_to_unit_box_centres_and_scales_longest_side_to_one():
    v = normalize_to_unit_box(np.array([[1.0, 2.0, 3.0], [5.0, 3.0, 4.0]]))
    np.testing.assert_allclose(v.max(0) - v.min(0), [1.0, 0.25, 0.25])
    np.testing.assert_allclose((v.max(0) + v.min(0)) / 2, 0.0)


@pytest.mark.parametrize(
    "pred, message",
    [
        (Mesh(np.zeros((0, 3)), np.zeros((0, 4), dtype=np.int64)), "pred: mesh has no faces"),
        (_mesh(np.zeros((3, 3)), [[0, 1, 2]]), "pred: mesh has a zero-extent"),
        (_mesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]]), "pred: mesh has zero surface area"),
        (_mesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 7]]), "pred: face index 7 out of range"),
    ],
)
def test_unusable_prediction_raises_value_error_naming_pred(pred, message):
    with pytest.raises(ValueError, match=message):
        mesh_metrics(pred, _sphere(0.5, 2), num_points=100)
