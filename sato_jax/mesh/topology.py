"""Face connectivity of -1-padded polygon meshes, vectorized with scipy.sparse.csgraph.

Every site that groups faces (UV islands from vt indices, procedural islands, orientation repair,
unwrap charts, LSCM pieces, UV charts) goes through `face_components` or, for a graph of its own
over the same half-edges, `half_edges` + `edge_keys` + `label_components`.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

Connectivity = Literal["edge", "vertex"]
CONNECTIVITIES: tuple[str, ...] = ("edge", "vertex")


def half_edges(faces) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sides of each face in winding order → (face_of, tail, head), each (H,) int64.

    faces: (F, 3) or (F, 4) int ids, -1 in the 4th column for a triangle (3 sides, else 4).
    Half-edges are listed face by face, side k running from corner k to corner k+1 (cyclic).
    """
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] not in (3, 4):
        raise ValueError(f"faces must be (F, 3) or (F, 4), got shape {faces.shape}")
    width = faces.shape[1]
    n_corner = np.where(faces[:, 3] >= 0, 4, 3)[:, None] if width == 4 else np.full((len(faces), 1), 3)
    slot = np.arange(width)[None, :]
    valid = (slot < n_corner).reshape(-1)
    head = np.take_along_axis(faces, (slot + 1) % n_corner, axis=1)
    face_of = np.repeat(np.arange(len(faces)), width)[valid]
    return face_of, faces.reshape(-1)[valid], head.reshape(-1)[valid]


def edge_keys(tail: np.ndarray, head: np.ndarray) -> np.ndarray:
    """(H,) int64 key of each undirected edge: equal for (a, b) and (b, a), sorting by (min, max).

    tail, head: (H,) non-negative int ids. Ids too large to pack in int64 are ranked first.
    """
    tail, head = np.asarray(tail, np.int64), np.asarray(head, np.int64)
    stride = int(max(tail.max(initial=0), head.max(initial=0))) + 1
    if stride > 3_000_000_000:  # stride**2 would overflow int64: pack dense ranks instead
        ranks = np.unique(np.concatenate([tail, head]), return_inverse=True)[1].reshape(-1)
        tail, head, stride = ranks[: len(tail)], ranks[len(tail) :], int(ranks.max()) + 1
    return np.minimum(tail, head) * stride + np.maximum(tail, head)


def label_components(num_nodes: int, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Connected components of the undirected graph with edges src[i]–dst[i] → (num_nodes,) int64.

    Components are numbered 0, 1, ... in the order of their lowest node (scipy's numbering).
    """
    import scipy.sparse  # lazy: keeps `import sato_jax.mesh` (and everything above it) light
    from scipy.sparse.csgraph import connected_components

    graph = scipy.sparse.coo_matrix((np.ones(len(src)), (src, dst)), shape=(num_nodes, num_nodes))
    return connected_components(graph, directed=False)[1].astype(np.int64)


def face_components(faces, connectivity: Connectivity = "edge") -> np.ndarray:
    """Connected components of faces → (F,) int64 ids 0..K-1, numbered by each component's first face.

    faces: (F, 3) or (F, 4) int ids (-1 in the 4th column for a triangle). The ids need not be
    vertex indices: map corners to any key first to connect through it, e.g. (position, vt) pairs
    for UV islands, or `faces + label * N` so no component crosses a label.
    connectivity: "edge" — faces sharing a side (the unordered pair of consecutive corner ids; all
    faces on a non-manifold edge connect); "vertex" — faces sharing any corner id.
    """
    faces = np.asarray(faces, dtype=np.int64)
    n_faces = len(faces)
    if connectivity not in CONNECTIVITIES:
        raise ValueError(f"connectivity must be one of {CONNECTIVITIES}, got {connectivity!r}")
    if n_faces == 0:
        return np.zeros(0, np.int64)
    if connectivity == "edge":
        face_of, tail, head = half_edges(faces)
        key = edge_keys(tail, head)
        order = np.argsort(key, kind="stable")
        key = key[order]
        same = key[1:] == key[:-1]  # consecutive half-edges of one edge: chain their faces
        src, dst = face_of[order][:-1][same], face_of[order][1:][same]
        return label_components(n_faces, src, dst)
    # Vertex connectivity: a face–corner-id incidence graph, face nodes first.
    face_of, corner, _ = half_edges(faces)
    corner = np.unique(corner, return_inverse=True)[1].reshape(-1)
    size = n_faces + int(corner.max()) + 1
    return label_components(size, face_of, n_faces + corner)[:n_faces]


def uv_islands(faces, faces_vt) -> np.ndarray:
    """(F,) int64 island id: faces connected through edges whose two corners share both the
    position index and the texture-coordinate index. faces, faces_vt: (F, 4) int, -1 padded."""
    faces = np.asarray(faces, np.int64)
    faces_vt = np.asarray(faces_vt, np.int64)
    if len(faces) == 0:
        return np.zeros(0, np.int64)
    # Dense id per (position, vt) corner pair; the padding column keeps its -1.
    pair = np.stack([faces.reshape(-1), faces_vt.reshape(-1)], axis=1)
    corner_id = np.unique(pair, axis=0, return_inverse=True)[1].reshape(faces.shape)
    return face_components(np.where(faces >= 0, corner_id, -1), "edge")
