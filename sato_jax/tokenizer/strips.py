"""Greedy strip extraction (paper Alg. 1, SPEC §2.3) over a `CleanMesh`.

Everything except the growth walk is vectorized: half-edges are grouped by sorting packed edge keys
(per island in UV mode, so growth never crosses an island), and for each half-edge the walk needs
(the face across, the vertex it adds, the next front half-edge) is precomputed. The walk itself is
one tight Python loop over plain lists.

Half-edge ``h = K*f + s`` (K = 3 in tri mode, 4 in quad mode) is the edge from corner ``s`` to
corner ``s+1`` (cyclic) of face ``f``; a triangle in quad mode has no slot 3.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sato_jax.tokenizer.cleanup import CleanMesh

_BOUNDARY = -2  # no face across
_NON_MANIFOLD = -1  # several faces across: scan the group in face order


@dataclasses.dataclass(frozen=True)
class Strips:
    """The strips of a mesh, concatenated.

    vertices:     (L,) int64 vertex ids (into `CleanMesh.keys`), strip after strip.
    strip_start:  (S,) int64 index into `vertices` of each strip's first vertex (ascending).
    island_start: (S,) bool, True for the first strip of each UV island (all False without UV mode).
    """

    vertices: np.ndarray
    strip_start: np.ndarray
    island_start: np.ndarray


def _half_edge_groups(tail, head, island, valid):
    """Pair each valid half-edge with the half-edges of the same undirected edge (and island).

    Returns (other (H,) int64: the single partner, _BOUNDARY or _NON_MANIFOLD; group_of: dict
    half-edge → index into groups, for non-manifold edges only; groups: per non-manifold edge, its
    half-edges in face order)."""
    n_half = len(tail)
    lo, hi = np.minimum(tail, head), np.maximum(tail, head)
    stride = int(max(hi.max(initial=0), 0)) + 1
    edge_key = lo * stride + hi  # < 2**54: vertex ids are < 2**27
    idx = np.flatnonzero(valid)
    n_islands = int(island.max(initial=0)) + 1
    # Within-group order only matters for non-manifold groups, which are re-sorted below, so the
    # faster unstable sort is fine for the packed key.
    if n_islands * stride * stride < 2**62:
        order = idx[np.argsort(island[idx] * (stride * stride) + edge_key[idx])]
    else:
        order = idx[np.lexsort((edge_key[idx], island[idx]))]
    k_sorted, i_sorted = edge_key[order], island[order]
    new_group = np.ones(len(order), bool)
    new_group[1:] = (k_sorted[1:] != k_sorted[:-1]) | (i_sorted[1:] != i_sorted[:-1])
    starts = np.flatnonzero(new_group)
    size = np.diff(np.append(starts, len(order)))
    group_id = np.cumsum(new_group) - 1  # per sorted half-edge
    size_of = size[group_id]
    other = np.full(n_half, _BOUNDARY, np.int64)
    pair_first = starts[size == 2]
    other[order[pair_first]] = order[pair_first + 1]
    other[order[pair_first + 1]] = order[pair_first]
    group_of: dict[int, int] = {}
    groups: list[list[int]] = []
    many = np.flatnonzero(size_of > 2)
    if len(many):
        other[order[many]] = _NON_MANIFOLD
        members = order.tolist()
        for g in np.flatnonzero(size > 2).tolist():
            group = sorted(members[starts[g] : starts[g] + size[g]])  # face order
            for h in group:
                group_of[h] = len(groups)
            groups.append(group)
    return other, group_of, groups


def extract_strips(mesh: CleanMesh, mode: str) -> Strips:
    """Decompose `mesh` into strips: seeds are taken in seed order, growth follows SPEC §2.3."""
    faces = mesh.faces
    n_faces = len(faces)
    if n_faces == 0:
        return Strips(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, bool))
    island = mesh.face_island if mesh.face_island is not None else np.zeros(n_faces, np.int64)
    if mode == "tri":
        seq, starts, seed_faces = _walk_tri(faces[:, :3], island)
    else:
        seq, starts, seed_faces = _walk_quad(faces, island)
    seed_faces = np.asarray(seed_faces, np.int64)
    island_start = np.zeros(len(seed_faces), bool)
    if mesh.face_island is not None:
        strip_island = mesh.face_island[seed_faces]
        island_start[0] = True
        island_start[1:] = strip_island[1:] != strip_island[:-1]
    return Strips(np.asarray(seq, np.int64), np.asarray(starts, np.int64), island_start)


def _strip_seeds(visited: list[bool], seq: list[int], starts: list[int], seeds: list[int]):
    """Each face not yet walked, in face order: marked visited, a strip opened at it (its start in
    ``seq`` and its seed face recorded), then yielded for the walk to extend."""
    for f in range(len(visited)):
        if visited[f]:
            continue
        visited[f] = True
        starts.append(len(seq))
        seeds.append(f)
        yield f


def _walk_tri(tris: np.ndarray, island: np.ndarray):
    """Triangle strips. tris: (F, 3) vertex ids in seed order. Returns (vertex list, starts, seeds)."""
    n_faces = len(tris)
    slot = np.arange(3)
    tail = tris.reshape(-1)
    head = tris[:, (slot + 1) % 3].reshape(-1)
    third = tris[:, (slot + 2) % 3].reshape(-1)
    other, group_of, groups = _half_edge_groups(tail, head, np.repeat(island, 3), np.ones(3 * n_faces, bool))
    cursor = [0] * len(groups)  # per non-manifold edge: members before it are visited
    # Entering face g through half-edge h2 with last strip vertex w, the new front (w, x) is the
    # slot after h2 when w is h2's head, else the slot before it.
    base = np.repeat(np.arange(n_faces) * 3, 3)
    after = base + np.tile((slot + 1) % 3, n_faces)
    before = base + np.tile((slot + 2) % 3, n_faces)

    # Seed: corners sorted by key (= by id); front (b, c) is the slot not touching a = min corner.
    seed = np.sort(tris, axis=1)
    seed_front = np.arange(n_faces) * 3 + (np.argmin(tris, axis=1) + 1) % 3

    other, third, head, after, before = (a.tolist() for a in (other, third, head, after, before))
    seed, seed_front = seed.reshape(-1).tolist(), seed_front.tolist()

    visited, seq, starts, seeds = [False] * n_faces, [], [], []  # seq/starts/seeds: list[int]
    append = seq.append
    for f in _strip_seeds(visited, seq, starts, seeds):
        b = 3 * f
        w = seed[b + 2]
        seq += seed[b : b + 3]
        h = seed_front[f]
        while True:
            h2 = other[h]
            if h2 >= 0:
                g = h2 // 3
                if visited[g]:
                    break
            elif h2 == _BOUNDARY:
                break
            else:  # non-manifold: first unvisited face in face order (amortized O(1) via cursor)
                gi = group_of[h]
                members, i = groups[gi], cursor[gi]
                while i < len(members) and visited[members[i] // 3]:
                    i += 1
                cursor[gi] = i
                if i == len(members):
                    break
                h2 = members[i]
                g = h2 // 3
            visited[g] = True
            x = third[h2]
            h = after[h2] if head[h2] == w else before[h2]
            append(x)
            w = x
    return seq, starts, seeds


def _walk_quad(faces: np.ndarray, island: np.ndarray):
    """Quad strips over mixed quads/triangles. faces: (F, 4) ids, -1 in column 3 for triangles.

    Half-edge h = 4f + s. For a quad, slot s runs corner s → s+1; the opposite slot is h ^ 2, and
    corner s+2 is its tail. A triangle uses slots 0..2 over its 3 corners."""
    n_faces = len(faces)
    is_tri = faces[:, 3] < 0
    slot = np.arange(4)
    n_corner = np.where(is_tri, 3, 4)[:, None]
    tail = faces.reshape(-1)
    head = np.take_along_axis(faces, (slot[None, :] + 1) % n_corner, axis=1).reshape(-1)
    valid = ~(is_tri[:, None] & (slot[None, :] == 3)).reshape(-1)
    other, group_of, groups = _half_edge_groups(tail, head, np.repeat(island, 4), valid)
    cursor = [0] * len(groups)

    # Quad seed (a, b, c, d): cyclic from the lowest corner towards its lower neighbour; emitted
    # (a, b, d, c); front edge (d, c) is slot i+2 walking forward, slot i+1 walking backward.
    # A triangle seed is its sorted corners (its own strip; slot 3 stays -1).
    low = np.argmin(np.where(faces < 0, np.iinfo(np.int64).max, faces), axis=1)
    rows = np.arange(n_faces)
    forward = faces[rows, (low + 1) % 4] < faces[rows, (low + 3) % 4]
    step = np.where(forward, 1, -1)[:, None]
    walk = faces[rows[:, None], (low[:, None] + step * slot[None, :]) % 4]  # (a, b, c, d)
    seed = np.where(is_tri[:, None], np.sort(faces, axis=1)[:, [1, 2, 3, 0]], walk[:, [0, 1, 3, 2]])
    seed_front = rows * 4 + np.where(forward, (low + 2) % 4, (low + 1) % 4)

    other, corners = other.tolist(), faces.reshape(-1).tolist()
    seed, seed_front = seed.reshape(-1).tolist(), seed_front.tolist()

    visited, seq, starts, seeds = [False] * n_faces, [], [], []  # seq/starts/seeds: list[int]
    append = seq.append
    for f in _strip_seeds(visited, seq, starts, seeds):
        b = 4 * f
        if seed[b + 3] < 0:  # a triangle seed is its own 3-vertex strip
            seq += seed[b : b + 3]
            continue
        seq += seed[b : b + 4]
        u, w = seed[b + 2], seed[b + 3]
        h = seed_front[f]
        while True:
            h2 = other[h]
            if h2 >= 0:
                g = h2 >> 2
                if visited[g]:
                    break
            elif h2 == _BOUNDARY:
                break
            else:  # non-manifold: first unvisited face in face order
                gi = group_of[h]
                members, i = groups[gi], cursor[gi]
                while i < len(members) and visited[members[i] >> 2]:
                    i += 1
                cursor[gi] = i
                if i == len(members):
                    break
                h2 = members[i]
                g = h2 >> 2
            visited[g] = True
            b = h2 & -4
            if corners[b + 3] < 0:  # a triangle across the front adds its vertex and ends the strip
                append(corners[b] + corners[b + 1] + corners[b + 2] - u - w)
                break
            far_head = corners[h2 ^ 2]  # corner s+2, adjacent to the entry edge's head
            far_tail = corners[b | ((h2 + 3) & 3)]  # corner s+3, adjacent to its tail
            if corners[h2] == u:
                u, w = far_tail, far_head
            else:
                u, w = far_head, far_tail
            append(u)
            append(w)
            h = h2 ^ 2
    return seq, starts, seeds
