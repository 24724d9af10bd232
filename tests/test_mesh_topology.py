"""Face connectivity: `face_components` under edge and vertex connectivity, and its building blocks."""

import numpy as np
import pytest

from sato_jax.mesh import face_components
from sato_jax.mesh.topology import edge_keys, half_edges, label_components

BOWTIE = np.array([[0, 1, 2], [2, 3, 4]])  # two triangles sharing only vertex 2


def _naive_components(faces, connectivity):
    """Union-find reference, numbered by first face."""
    parent = list(range(len(faces)))

    def find(i):
        while parent[i] != i:
            i = parent[i]
        return i

    def sides(f):
        c = [int(x) for x in f if x >= 0]
        if connectivity == "vertex":
            return set(c)
        return {frozenset((c[k], c[(k + 1) % len(c)])) for k in range(len(c))}

    keys = [sides(f) for f in faces]
    for i in range(len(faces)):
        for j in range(i):
            if keys[i] & keys[j]:
                parent[find(i)] = find(j)
    roots, out = {}, []
    for i in range(len(faces)):
        out.append(roots.setdefault(find(i), len(roots)))
    return np.array(out, np.int64)


def test_faces_sharing_only_a_vertex_connect_under_vertex_but_not_edge_connectivity():
    assert face_components(BOWTIE, "vertex").tolist() == [0, 0]
    assert face_components(BOWTIE, "edge").tolist() == [0, 1]
    assert face_components(BOWTIE).tolist() == [0, 1]  # edge is the default


def test_quads_and_padded_triangles_connect_through_their_real_sides_only():
    # A quad and a triangle (padding -1): the quad's side (3, 0) is shared; the triangle's padding is not.
    faces = np.array([[0, 1, 2, 3], [3, 0, 4, -1], [5, 6, 7, -1], [7, 8, 5, -1]])
    assert face_components(faces, "edge").tolist() == [0, 0, 1, 1]
    # The quad's diagonal (0, 2) is no side: a triangle on it touches the quad only at vertices.
    diagonal = np.array([[0, 1, 2, 3], [0, 2, 9, -1]])
    assert face_components(diagonal, "edge").tolist() == [0, 1]
    assert face_components(diagonal, "vertex").tolist() == [0, 0]


def test_every_face_on_a_non_manifold_edge_connects_and_labels_can_split_components():
    fan = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    assert face_components(fan, "edge").tolist() == [0, 0, 0]
    label = np.array([0, 1, 0])
    assert face_components(fan + label[:, None] * 5, "edge").tolist() == [0, 1, 0]


def test_numbering_follows_first_face_and_matches_a_union_find_reference():
    rng = np.random.default_rng(0)
    for trial in range(40):
        n_vertices = int(rng.integers(4, 30))
        faces = rng.integers(0, n_vertices, size=(int(rng.integers(1, 25)), 4))
        faces[rng.random(len(faces)) < 0.5, 3] = -1
        for connectivity in ("edge", "vertex"):
            got = face_components(faces, connectivity)
            assert got.dtype == np.int64
            np.testing.assert_array_equal(got, _naive_components(faces, connectivity), err_msg=str(trial))


def test_empty_input_and_bad_arguments():
    assert face_components(np.zeros((0, 4), np.int64), "vertex").shape == (0,)
    with pytest.raises(ValueError, match="connectivity"):
        face_components(BOWTIE, "corner")
    with pytest.raises(ValueError, match=r"\(F, 3\) or \(F, 4\)"):
        face_components(np.zeros((2, 5), np.int64))


def test_half_edges_walk_each_face_in_winding_order_and_edge_keys_ignore_direction():
    face_of, tail, head = half_edges(np.array([[0, 1, 2, -1], [2, 1, 3, 4]]))
    assert face_of.tolist() == [0, 0, 0, 1, 1, 1, 1]
    assert list(zip(tail.tolist(), head.tolist())) == [(0, 1), (1, 2), (2, 0), (2, 1), (1, 3), (3, 4), (4, 2)]
    key = edge_keys(tail, head)
    assert key[1] == key[3] and len(set(key.tolist())) == 6
    big = np.array([10**12, 5]), np.array([5, 10**12])  # too large to pack directly: ranked first
    assert edge_keys(*big)[0] == edge_keys(*big)[1]


def test_label_components_numbers_components_by_lowest_node():
    assert label_components(5, np.array([4, 1]), np.array([2, 3])).tolist() == [0, 1, 2, 1, 2]
