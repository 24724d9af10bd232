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

    Returns (other (H,) int64: the single partner, _BOUNDARY or _NON_MANIFOLD; group_start,
    group_end (H,) into `members`; members (M,) half-edges sorted by (island, edge, half-edge id))."""
    n_half = len(tail)
    lo, hi = np.minimum(tail, head), np.maximum(tail, head)
    stride = int(max(hi.max(initial=0), 0)) + 1
    edge_key = lo * stride + hi  # < 2**54: vertex ids are < 2**27
    idx = np.flatnonzero(valid)
    order = idx[np.lexsort((idx, edge_key[idx], island[idx]))]
    k_sorted, i_sorted = edge_key[order], island[order]
    new_group = np.ones(len(order), bool)
    new_group[1:] = (k_sorted[1:] != k_sorted[:-1]) | (i_sorted[1:] != i_sorted[:-1])
    starts = np.flatnonzero(new_group)
    ends = np.append(starts[1:], len(order))
    size = ends - starts
    group_of = np.cumsum(new_group) - 1
    other = np.full(n_half, _BOUNDARY, np.int64)
    group_start = np.zeros(n_half, np.int64)
    group_end = np.zeros(n_half, np.int64)
    group_start[order] = starts[group_of]
    group_end[order] = ends[group_of]
    size_of = size[group_of]
    pair = size_of == 2
    first = starts[group_of] == np.arange(len(order))
    partner = np.where(
        first, np.minimum(np.arange(len(order)) + 1, len(order) - 1), np.arange(len(order)) - 1
    )
    other[order[pair]] = order[partner[pair]]
    other[order[size_of > 2]] = _NON_MANIFOLD
    return other, group_start, group_end, order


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


def _walk_tri(tris: np.ndarray, island: np.ndarray):
    """Triangle strips. tris: (F, 3) vertex ids in seed order. Returns (vertex list, starts, seeds)."""
    n_faces = len(tris)
    slot = np.arange(3)
    tail = tris.reshape(-1)
    head = tris[:, (slot + 1) % 3].reshape(-1)
    third = tris[:, (slot + 2) % 3].reshape(-1)
    face_base = np.repeat(np.arange(n_faces) * 3, 3)
    slot_of = np.tile(slot, n_faces)
    next_if_head = face_base + (slot_of + 1) % 3  # last vertex w is this edge's head: front (w, x)
    next_if_tail = face_base + (slot_of + 2) % 3  # w is the tail: front (x, w) as an edge
    other, g_start, g_end, members = _half_edge_groups(
        tail, head, np.repeat(island, 3), np.ones(3 * n_faces, bool)
    )

    # Seed: corners sorted by key (= by id); front (b, c) is the slot not touching a = min corner.
    lowest = np.argmin(tris, axis=1)
    seed_sorted = np.sort(tris, axis=1)
    seed_front = np.arange(n_faces) * 3 + (lowest + 1) % 3

    other, third, head = other.tolist(), third.tolist(), head.tolist()
    next_if_head, next_if_tail = next_if_head.tolist(), next_if_tail.tolist()
    g_start, g_end, members = g_start.tolist(), g_end.tolist(), members.tolist()
    seed_a, seed_b, seed_c = (seed_sorted[:, i].tolist() for i in range(3))
    seed_front = seed_front.tolist()

    visited = [False] * n_faces
    seq: list[int] = []
    starts: list[int] = []
    seeds: list[int] = []
    append = seq.append
    for f in range(n_faces):
        if visited[f]:
            continue
        visited[f] = True
        starts.append(len(seq))
        seeds.append(f)
        w = seed_c[f]
        append(seed_a[f])
        append(seed_b[f])
        append(w)
        h = seed_front[f]
        while True:
            h2 = other[h]
            if h2 >= 0:
                g = h2 // 3
                if visited[g]:
                    break
            elif h2 == _BOUNDARY:
                break
            else:  # non-manifold: first unvisited face in face order
                for i in range(g_start[h], g_end[h]):
                    c = members[i]
                    if not visited[c // 3]:
                        h2 = c
                        break
                if h2 < 0:
                    break
                g = h2 // 3
            visited[g] = True
            x = third[h2]
            h = next_if_head[h2] if head[h2] == w else next_if_tail[h2]
            append(x)
            w = x
    return seq, starts, seeds


def _walk_quad(faces: np.ndarray, island: np.ndarray):
    """Quad strips over mixed quads/triangles. faces: (F, 4) ids, -1 in column 3 for triangles."""
    n_faces = len(faces)
    is_tri = faces[:, 3] < 0
    slot = np.arange(4)
    # Triangles use slots 0..2 cyclically over 3 corners; quads all 4 slots over 4 corners.
    n_corner = np.where(is_tri, 3, 4)[:, None]
    corner = lambda offset: np.take_along_axis(faces, (slot[None, :] + offset) % n_corner, axis=1)  # noqa: E731
    tail = corner(0).reshape(-1)
    head = corner(1).reshape(-1)
    far_of_head = corner(2).reshape(-1)  # quad: corner adjacent to head; triangle: the third vertex
    far_of_tail = corner(3).reshape(-1)  # quad: corner adjacent to tail
    valid = ~(is_tri[:, None] & (slot[None, :] == 3)).reshape(-1)
    next_front = (np.arange(n_faces)[:, None] * 4 + (slot[None, :] + 2) % 4).reshape(-1)
    other, g_start, g_end, members = _half_edge_groups(tail, head, np.repeat(island, 4), valid)

    # Quad seed (a, b, c, d): cyclic from the lowest corner towards its lower neighbour; emitted
    # (a, b, d, c); front edge (d, c) is slot i+2 walking forward, slot i+1 walking backward.
    low = np.argmin(np.where(faces < 0, np.iinfo(np.int64).max, faces), axis=1)
    rows = np.arange(n_faces)[:, None]
    nxt = faces[rows[:, 0], (low + 1) % 4]
    prv = faces[rows[:, 0], (low + 3) % 4]
    forward = nxt < prv
    step = np.where(forward, 1, -1)[:, None]
    walk = faces[rows, (low[:, None] + step * np.arange(4)[None, :]) % 4]  # (a, b, c, d)
    seed_quad = walk[:, [0, 1, 3, 2]]
    seed_front = np.arange(n_faces) * 4 + np.where(forward, (low + 2) % 4, (low + 1) % 4)
    seed_tri = np.sort(faces[:, :3], axis=1)

    other, tail, far_of_head, far_of_tail = (
        other.tolist(),
        tail.tolist(),
        far_of_head.tolist(),
        far_of_tail.tolist(),
    )
    next_front = next_front.tolist()
    g_start, g_end, members = g_start.tolist(), g_end.tolist(), members.tolist()
    is_tri = is_tri.tolist()
    seed_quad, seed_tri, seed_front = seed_quad.tolist(), seed_tri.tolist(), seed_front.tolist()

    visited = [False] * n_faces
    seq: list[int] = []
    starts: list[int] = []
    seeds: list[int] = []
    append = seq.append
    for f in range(n_faces):
        if visited[f]:
            continue
        visited[f] = True
        starts.append(len(seq))
        seeds.append(f)
        if is_tri[f]:  # a triangle seed is its own 3-vertex strip
            seq.extend(seed_tri[f])
            continue
        a, b, d, c = seed_quad[f]
        seq.extend((a, b, d, c))
        u = d
        h = seed_front[f]
        while True:
            h2 = other[h]
            if h2 >= 0:
                g = h2 >> 2
                if visited[g]:
                    break
            elif h2 == _BOUNDARY:
                break
            else:
                for i in range(g_start[h], g_end[h]):
                    cand = members[i]
                    if not visited[cand >> 2]:
                        h2 = cand
                        break
                if h2 < 0:
                    break
                g = h2 >> 2
            visited[g] = True
            if is_tri[g]:  # a triangle across the front adds its vertex and ends the strip
                append(far_of_head[h2])
                break
            if tail[h2] == u:
                p, r = far_of_tail[h2], far_of_head[h2]
            else:
                p, r = far_of_head[h2], far_of_tail[h2]
            append(p)
            append(r)
            u = p
            h = next_front[h2]
    return seq, starts, seeds
