"""Paper filters: duplicate merging, and each reject reason on a crafted bad mesh."""

import numpy as np
import pytest
from conftest import MISSING_MESHES, shared_mesh_paths

from sato_jax.data.config import FilterConfig
from sato_jax.data.filters import (
    REJECT_REASONS,
    face_count,
    filter_mesh,
    merge_duplicate_vertices,
    non_manifold_edge_count,
)
from sato_jax.data.procedural import generate
from sato_jax.mesh import Mesh

RELAXED = FilterConfig(
    min_faces=1, max_faces=10**6, max_vertex_face_ratio=10.0, min_islands=1, max_islands=10**6
)


def _tris(vertices, tris, island=None):
    faces = np.concatenate([np.asarray(tris, np.int64), -np.ones((len(tris), 1), np.int64)], axis=1)
    return Mesh(np.asarray(vertices, np.float64), faces, None if island is None else np.asarray(island))


def _tetra():
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    return _tris(v, [[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])


def test_merge_duplicate_vertices_welds_split_seams_and_drops_unreferenced():
    # Two triangles sharing an edge whose vertices are duplicated (+1e-12 noise), plus a stray vertex.
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 1e-12], [0, 1, 0], [1, 1, 0], [5, 5, 5]]
    mesh = merge_duplicate_vertices(_tris(v, [[0, 1, 2], [3, 5, 4]]), tolerance=1e-8)
    assert mesh.num_vertices == 4
    assert np.array_equal(mesh.faces[:, :3], [[0, 1, 2], [1, 3, 2]])


def test_merge_duplicate_vertices_keeps_distinct_close_vertices_apart():
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1e-3]]
    mesh = merge_duplicate_vertices(_tris(v, [[0, 1, 2], [3, 1, 2]]), tolerance=1e-8)
    assert mesh.num_vertices == 4


def test_non_manifold_edge_is_counted_and_rejected():
    # Three triangles on the edge (0, 1): a "book" with three pages.
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]]
    mesh = _tris(v, [[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    assert non_manifold_edge_count(mesh.faces) == 1
    res = filter_mesh(mesh, RELAXED)
    assert res.reason == "non_manifold" and res.mesh is None
    assert filter_mesh(mesh, FilterConfig(**{**RELAXED.__dict__, "reject_non_manifold": False})).accepted


def test_duplicate_vertices_that_weld_into_a_non_manifold_edge_are_rejected_after_merging():
    # Two separate triangle pairs whose shared edges coincide in space: manifold until welded.
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 0], [1, 0, 0], [0, 0, 1]]
    mesh = _tris(v, [[0, 1, 2], [1, 0, 3], [4, 5, 6]])
    assert non_manifold_edge_count(mesh.faces) == 0
    assert filter_mesh(mesh, RELAXED).reason == "non_manifold"


def test_face_count_bounds_reject_with_their_reason():
    box = generate("rounded_box", 0)
    n = face_count(box.faces, "triangles")
    assert face_count(box.faces, "polygons") == box.num_faces < n
    assert (
        filter_mesh(box, FilterConfig(**{**RELAXED.__dict__, "min_faces": n + 1})).reason == "too_few_faces"
    )
    assert (
        filter_mesh(box, FilterConfig(**{**RELAXED.__dict__, "max_faces": n - 1})).reason == "too_many_faces"
    )
    assert filter_mesh(box, FilterConfig(**{**RELAXED.__dict__, "min_faces": n, "max_faces": n})).accepted
    polys = FilterConfig(**{**RELAXED.__dict__, "count_faces_as": "polygons", "max_faces": box.num_faces - 1})
    assert filter_mesh(box, polys).reason == "too_many_faces"


def test_triangle_soup_fails_the_vertex_face_ratio():
    rng = np.random.default_rng(0)
    soup = _tris(rng.random((30, 3)), np.arange(30).reshape(10, 3))  # V/F = 3
    res = filter_mesh(soup, FilterConfig(**{**RELAXED.__dict__, "max_vertex_face_ratio": 1.0}))
    assert res.reason == "vertex_face_ratio"
    assert filter_mesh(_tetra(), FilterConfig(**{**RELAXED.__dict__, "max_vertex_face_ratio": 1.0})).accepted


def test_island_count_is_checked_only_for_uv_configs():
    mesh = generate("table", 0)  # 30 islands
    few = FilterConfig(**{**RELAXED.__dict__, "min_islands": 31})
    many = FilterConfig(**{**RELAXED.__dict__, "max_islands": 29})
    assert filter_mesh(mesh, few, uv=True).reason == "too_few_islands"
    assert filter_mesh(mesh, many, uv=True).reason == "too_many_islands"
    assert filter_mesh(mesh, few, uv=False).accepted
    no_uv = Mesh(mesh.vertices, mesh.faces, None)
    assert filter_mesh(no_uv, RELAXED, uv=True).reason == "no_uv_islands"


def test_broken_arrays_are_rejected_not_raised():
    tet = _tetra()
    nan = Mesh(np.where(np.arange(12).reshape(4, 3) == 5, np.nan, tet.vertices), tet.faces)
    assert filter_mesh(nan, RELAXED).reason == "non_finite"
    bad = Mesh(tet.vertices, np.where(tet.faces == 3, 9, tet.faces))
    assert filter_mesh(bad, RELAXED).reason == "bad_indices"
    empty = Mesh(tet.vertices, np.zeros((0, 4), np.int64))
    assert filter_mesh(empty, RELAXED).reason == "empty"


def test_every_reason_is_declared():
    assert len(set(REJECT_REASONS)) == len(REJECT_REASONS)
    assert {"non_manifold", "too_few_faces", "too_many_faces", "vertex_face_ratio", "unreadable"} <= set(
        REJECT_REASONS
    )


@pytest.mark.skipif(not shared_mesh_paths(), reason=MISSING_MESHES)
def test_real_meshes_get_the_expected_verdicts(shared_meshes_dir):
    from sato_jax.mesh import load_mesh

    paper = FilterConfig()
    lantern = load_mesh(shared_meshes_dir / "kenney_lanternDouble.obj")  # 36 non-manifold edges
    assert filter_mesh(lantern, paper).reason == "non_manifold"
    spot = load_mesh(shared_meshes_dir / "spot_quadrangulated.obj")  # 2928 quads, 13 islands
    res = filter_mesh(spot, paper, uv=True)
    assert res.accepted and res.mesh.num_faces == 2928
    cage = load_mesh(shared_meshes_dir / "spot_control_mesh.obj")  # 180 polygons
    assert filter_mesh(cage, paper).reason == "too_few_faces"


def test_merging_a_mesh_split_into_two_vertex_copies_restores_its_geometry():
    mesh = generate("table", 0)
    n = mesh.num_vertices
    copy = np.where(np.arange(mesh.num_faces) % 2 == 1, n, 0)[:, None]  # odd faces use the second copy
    split = Mesh(np.vstack([mesh.vertices, mesh.vertices]), np.where(mesh.faces >= 0, mesh.faces + copy, -1))
    merged = merge_duplicate_vertices(split)
    real = mesh.faces >= 0
    assert merged.num_vertices == n
    np.testing.assert_array_equal(merged.vertices[merged.faces[real]], mesh.vertices[mesh.faces[real]])
    assert non_manifold_edge_count(merged.faces) == 0
