"""The built-in procedural dataset: valid, artist-like, deterministic meshes."""

import numpy as np
import pytest

from sato_jax.data.filters import face_sides
from sato_jax.data.procedural import FAMILIES, MAX_FACES, MIN_FACES, generate, procedural_mesh
from sato_jax.mesh import triangulate_faces

SEEDS = (0, 1, 7)


def _signed_volume(vertices, faces):
    tris, _ = triangulate_faces(faces)
    v = vertices[tris]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6)


def _directed_sides(faces):
    corners = np.where(faces >= 0, faces, faces[:, :1])
    nxt = np.roll(corners, -1, axis=1)
    keep = corners != nxt
    return np.stack([corners[keep], nxt[keep]], axis=1)


def test_at_least_ten_families():
    assert len(FAMILIES) >= 10


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("seed", SEEDS)
def test_family_is_closed_manifold_outward_and_within_face_budget(family, seed):
    mesh = generate(family, seed)
    faces = mesh.faces
    assert faces.shape[1] == 4 and faces.dtype == np.int64
    assert MIN_FACES <= len(faces) <= MAX_FACES
    assert MIN_FACES <= len(triangulate_faces(faces)[0]) <= MAX_FACES
    _, uses = np.unique(face_sides(faces), axis=0, return_counts=True)
    assert np.all(uses == 2), "every edge is shared by exactly two faces (closed, edge-manifold)"
    _, directed = np.unique(_directed_sides(faces), axis=0, return_counts=True)
    assert np.all(directed == 1), "consistent winding: each directed edge is used once"
    assert _signed_volume(mesh.vertices, faces) > 0, "faces wind outward"
    used = np.zeros(mesh.num_vertices, bool)
    used[faces[faces >= 0]] = True
    assert used.all(), "no unreferenced vertices"
    assert mesh.is_quad().mean() > 0.5, "quad-dominant"


@pytest.mark.parametrize("family", FAMILIES)
def test_islands_are_dense_and_edge_connected(family):
    mesh = generate(family, 3)
    island = mesh.face_island
    k = island.max() + 1
    assert set(np.unique(island)) == set(range(k))
    # Union-find over faces that share an edge within the same island: one root per island.
    faces = mesh.faces
    parent = np.arange(len(faces))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    edge_face = {}
    for f, row in enumerate(faces):
        corners = row[row >= 0]
        for a, b in zip(corners, np.roll(corners, -1)):
            edge_face.setdefault((min(a, b), max(a, b)), []).append(f)
    for fs in edge_face.values():
        for g in fs[1:]:
            if island[g] == island[fs[0]]:
                parent[find(g)] = find(fs[0])
    roots = {find(f) for f in range(len(faces))}
    assert len(roots) == k


@pytest.mark.parametrize("family", FAMILIES)
def test_same_seed_same_mesh_and_different_seed_different_mesh(family):
    a, b, c = generate(family, 5), generate(family, 5), generate(family, 6)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert np.array_equal(a.face_island, b.face_island)
    assert a.vertices.shape != c.vertices.shape or not np.allclose(a.vertices, c.vertices)


@pytest.mark.parametrize("family", FAMILIES)
def test_triangulated_variant_is_the_fan_split_of_the_quad_mesh(family):
    quad, tri = generate(family, 2), generate(family, 2, quad=False)
    assert np.array_equal(quad.vertices, tri.vertices)
    assert np.all(tri.faces[:, 3] == -1)
    expected, src = triangulate_faces(quad.faces)
    assert np.array_equal(tri.faces[:, :3], expected)
    assert np.array_equal(tri.face_island, quad.face_island[src])


def test_procedural_mesh_cycles_through_families_in_order():
    for i in range(len(FAMILIES) + 2):
        mesh = procedural_mesh(i, seed=0)
        ref = generate(FAMILIES[i % len(FAMILIES)], (0, i))
        assert np.array_equal(mesh.faces, ref.faces)
    only = procedural_mesh(3, seed=0, families=["torus"])
    assert np.array_equal(only.faces, generate("torus", (0, 3)).faces)


def test_unknown_family_is_an_error_naming_it():
    with pytest.raises(ValueError, match="'teapot'"):
        generate("teapot", 0)


@pytest.mark.parametrize("family", FAMILIES)
def test_family_round_trips_through_the_tokenizer_in_every_mode(family):
    from sato_jax.tokenizer import roundtrip_exact

    mesh = generate(family, 1)
    for mode in ("tri", "quad"):
        for island in (None, mesh.face_island):
            assert roundtrip_exact(mesh.vertices, mesh.faces, mode=mode, face_island=island), (
                mode,
                island is None,
            )
