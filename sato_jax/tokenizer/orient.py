"""Orientation repair for decoded meshes (SPEC §2.5), vectorized with a parity graph.

The token format does not carry a seed face's winding, so decoded winding is consistent only within
a strip. `orient_faces` makes it consistent per edge-connected component and outward on closed ones.
"""

from __future__ import annotations

import numpy as np

from sato_jax.mesh.topology import edge_keys, half_edges, label_components


def _flip(faces: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Reverse the winding of faces[mask]: triangle (a,b,c) → (a,c,b), quad (a,b,c,d) → (a,d,c,b)."""
    out = faces.copy()
    quad = faces[:, 3] >= 0
    tri_rows, quad_rows = mask & ~quad, mask & quad
    out[tri_rows, 1], out[tri_rows, 2] = faces[tri_rows, 2], faces[tri_rows, 1]
    out[quad_rows, 1], out[quad_rows, 3] = faces[quad_rows, 3], faces[quad_rows, 1]
    return out


def orient_faces(faces, vertices, position_keys=None) -> np.ndarray:
    """Re-wind faces consistently per connected component, outward on closed components.

    faces: (F, 4) int (-1 in the last column for triangles); vertices: (N, 3) float;
    position_keys: (N,) int, vertices with equal keys count as one point for connectivity (e.g. the
    quantized cell, so UV seams that split vertices do not split components); default: vertex id.
    Faces meet through manifold edges only (exactly two faces); a component that cannot be oriented
    (Möbius-like) keeps its input winding; a component is closed when it has no boundary or
    non-manifold edge, and is flipped when its signed volume is negative. Returns (F, 4) int64.
    """
    faces = np.asarray(faces, dtype=np.int64)
    vertices = np.asarray(vertices, dtype=np.float64)
    n_faces = len(faces)
    if n_faces == 0:
        return faces.copy()
    if position_keys is None:
        pid = np.arange(len(vertices))
    else:
        pid = np.unique(np.asarray(position_keys), return_inverse=True)[1].reshape(-1)
    corners = np.where(faces >= 0, pid[np.maximum(faces, 0)], -1)
    quad = faces[:, 3] >= 0
    face_of, tail, head = half_edges(corners)
    key = edge_keys(tail, head)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    new = np.ones(len(ks), bool)
    new[1:] = ks[1:] != ks[:-1]
    gid = np.cumsum(new) - 1
    size = np.bincount(gid)[gid]
    # Manifold edge: a group of exactly two half-edges; the pair is (i, i+1) in sorted order.
    first_of_pair = np.flatnonzero((size == 2) & new)
    a, b = order[first_of_pair], order[first_of_pair + 1]
    fa, fb = face_of[a], face_of[b]
    real = fa != fb
    a, b, fa, fb = a[real], b[real], fa[real], fb[real]
    same_direction = tail[a] == tail[b]  # both faces walk the edge the same way: one must flip
    # Node 2f = face f as is, 2f+1 = face f flipped.
    src = np.concatenate([2 * fa, 2 * fa + 1])
    dst = np.concatenate([2 * fb + same_direction, 2 * fb + 1 - same_direction])
    label = label_components(2 * n_faces, src, dst)
    keep_label, flip_label = label[0::2], label[1::2]
    group = np.minimum(keep_label, flip_label)
    _, canon = np.unique(group, return_index=True)
    group_rank = np.searchsorted(np.unique(group), group)
    orientable = keep_label != flip_label
    flip = orientable & (keep_label != keep_label[canon[group_rank]])
    out = _flip(faces, flip)

    # Outward on closed components: no boundary / non-manifold edge in the component.
    open_face = np.zeros(n_faces, bool)
    open_face[face_of[order[size != 2]]] = True
    n_groups = len(canon)
    group_open = np.bincount(group_rank, weights=open_face, minlength=n_groups) > 0
    v = vertices[np.maximum(out, 0)]  # (F, 4, 3)
    vol = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2]))
    vol += np.where(quad, np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 2], v[:, 3])), 0.0)
    group_vol = np.bincount(group_rank, weights=vol, minlength=n_groups)
    inward = (
        ~group_open
        & (group_vol < 0)
        & np.bincount(group_rank, weights=orientable, minlength=n_groups).astype(bool)
    )
    return _flip(out, inward[group_rank])
