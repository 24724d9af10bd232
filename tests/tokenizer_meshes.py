"""Small procedural meshes for tokenizer tests: closed quad tori, open grids, mixed tri/quad, fins."""

from __future__ import annotations

import numpy as np


def torus(nu: int, nv: int, rng: np.random.Generator | None = None, jitter: float = 0.0):
    """Closed quad torus: vertices (nu*nv, 3) float64, faces (nu*nv, 4) int64 (consistently wound)."""
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a, b = 2 * np.pi * i / nu, 2 * np.pi * j / nv
    v = np.stack([(2 + np.cos(b)) * np.cos(a), (2 + np.cos(b)) * np.sin(a), np.sin(b)], -1).reshape(-1, 3)
    if rng is not None and jitter:
        v = v + rng.normal(scale=jitter, size=v.shape)

    def idx(ii, jj):
        return (ii % nu) * nv + (jj % nv)

    f = np.stack([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)], -1).reshape(-1, 4)
    return v, f.astype(np.int64)


def grid(nx: int, ny: int, rng: np.random.Generator | None = None):
    """Open quad grid on a bumpy height field: ((nx+1)*(ny+1), 3) vertices, (nx*ny, 4) faces."""
    x, y = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), indexing="ij")
    z = 0.3 * np.sin(x * 0.7) * np.cos(y * 0.5)
    if rng is not None:
        z = z + rng.normal(scale=0.05, size=z.shape)
    v = np.stack([x, y, z], -1).reshape(-1, 3).astype(np.float64)
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")

    def idx(ii, jj):
        return ii * (ny + 1) + jj

    f = np.stack([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)], -1).reshape(-1, 4)
    return v, f.astype(np.int64)


def split_some_quads(faces: np.ndarray, rng: np.random.Generator, fraction: float) -> np.ndarray:
    """Split a random `fraction` of quads into two triangles (along a random diagonal) in place of
    the quad; returns (F', 4) mixed faces, -1 padded."""
    out = []
    for f in faces:
        if rng.random() < fraction:
            if rng.random() < 0.5:
                out += [[f[0], f[1], f[2], -1], [f[0], f[2], f[3], -1]]
            else:
                out += [[f[0], f[1], f[3], -1], [f[1], f[2], f[3], -1]]
        else:
            out.append(list(f))
    return np.asarray(out, np.int64).reshape(-1, 4)


def shuffle_mesh(vertices, faces, rng: np.random.Generator, face_island=None):
    """Permute faces, rotate each face's corners cyclically and permute vertex ids (same mesh)."""
    perm_v = rng.permutation(len(vertices))
    inv = np.argsort(perm_v)
    v = vertices[perm_v]
    f = np.where(faces >= 0, inv[np.maximum(faces, 0)], -1)
    order = rng.permutation(len(f))
    f = f[order]
    rows = []
    for face in f:
        n = 4 if face[3] >= 0 else 3
        s = int(rng.integers(n))
        c = list(face[:n])
        rows.append(c[s:] + c[:s] + [-1] * (4 - n))
    isl = None if face_island is None else np.asarray(face_island)[order]
    return v, np.asarray(rows, np.int64).reshape(-1, 4), isl


def fin():
    """Three triangles sharing the edge (0, 1) plus a quad on another edge: a non-manifold edge."""
    v = np.array(
        [[0, 0, 0], [0, 0, 1], [1, 0, 0.5], [-1, 0.2, 0.5], [0, 1, 0.5], [1, 1, 1], [1, 1, 0]], float
    )
    f = np.array([[0, 1, 2, -1], [1, 0, 3, -1], [0, 1, 4, -1], [2, 1, 5, 6]], np.int64)
    return v, f


# Two quads sharing an edge, UV seam between them, a missing mtllib, negative indices, v/vt/vn corners.
QUAD_OBJ = """\
mtllib missing.mtl
o two_quads
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 2 0 0
v 2 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vt 0.5 0
vt 0.5 1
vn 0 0 1
usemtl none
f 1/1/1 2/2/1 3/3/1 4/4/1
f -5/5/1 -2/2/1 -1/3/1 -4/6/1
"""


def edge_fan(k: int = 40, seed: int = 0):
    """k triangles sharing the edge (0, 1), apexes below it (so most strips start across that edge),
    plus quads hanging off some apexes: a heavily non-manifold edge."""
    rng = np.random.default_rng(seed)
    apex = rng.normal(size=(k, 3)) * [1, 1, 0.1] - [0, 0, 1]
    v = np.concatenate([[[0, 0, 0], [0, 0, 1]], apex, apex[: k // 2] + [0.3, 0.3, -0.5]])
    tris = np.stack(
        [np.zeros(k, np.int64), np.ones(k, np.int64), np.arange(2, k + 2), -np.ones(k, np.int64)], 1
    )
    j = np.arange(k // 2 - 1)
    quads = np.stack([np.ones(len(j), np.int64), j + 2, j + 2 + k, j + 3 + k], 1)
    return v, np.concatenate([tris, quads]).astype(np.int64)
