"""Slow, obviously-correct reference tokenizer written from the SPEC §2 text with plain Python
containers. Tests assert the fast NumPy implementation matches it token for token."""

from __future__ import annotations

import math

import numpy as np

C1GEO, C1T, C1UV, C2, C3 = 0, 64, 128, 192, 704
BOS, EOS, PAD, VOCAB = 4800, 4801, 4802, 4803


def ref_quantize(vertices) -> list[tuple[int, int, int]]:
    """§2.1 formula per coordinate with Python floats (IEEE float64, same operations)."""
    rows = [tuple(float(x) for x in row) for row in np.asarray(vertices, dtype=np.float64)]
    lo = [min(r[i] for r in rows) for i in range(3)]
    hi = [max(r[i] for r in rows) for i in range(3)]
    extent = max(hi[i] - lo[i] for i in range(3)) or 1.0
    return [
        tuple(
            min(max(math.floor(((r[i] - (lo[i] + hi[i]) / 2) / extent + 0.5) * 512), 0), 511)
            for i in range(3)
        )
        for r in rows
    ]


def key(cell):
    """Vertex order key (z, y, x)."""
    return (cell[2], cell[1], cell[0])


def codes(cell):
    x, y, z = cell
    c1 = ((z // 128) * 4 + y // 128) * 4 + x // 128
    c2 = (((z // 16) % 8) * 8 + (y // 16) % 8) * 8 + (x // 16) % 8
    c3 = ((z % 16) * 16 + y % 16) * 16 + x % 16
    return c1, c2, c3


def ref_clean_faces(vertices, faces, mode, face_island=None):
    """Clean-up steps 1-4 → list of (face as tuple of cells, island label), in input order."""
    cells = ref_quantize(vertices)
    islands = [None] * len(faces) if face_island is None else [int(i) for i in face_island]
    out = []
    seen = set()
    for face, isl in zip(np.asarray(faces).tolist(), islands):
        corners = [cells[i] for i in face if i >= 0]  # step 1: merge = identify by cell
        n = len(corners)
        corners = [c for i, c in enumerate(corners) if c != corners[(i + 1) % n]]  # step 2
        if len(corners) < 3 or len(set(corners)) != len(corners):
            continue
        if mode == "tri" and len(corners) == 4:  # step 3: fan from the first corner
            polys = [(corners[0], corners[1], corners[2]), (corners[0], corners[2], corners[3])]
        else:
            polys = [tuple(corners)]
        for p in polys:  # step 4: same vertex set as an earlier face
            if frozenset(p) in seen:
                continue
            seen.add(frozenset(p))
            out.append((p, isl))
    return out


def ref_strips(vertices, faces, mode, face_island=None):
    """Strip extraction → list of (strip vertex cells, island label, is first strip of its island)."""
    clean = ref_clean_faces(vertices, faces, mode, face_island)
    order = sorted(range(len(clean)), key=lambda i: tuple(sorted(key(c) for c in clean[i][0])))
    faces_sorted = [clean[i][0] for i in order]
    island_of = [clean[i][1] for i in order]
    edge_faces: dict[frozenset, list[int]] = {}
    for fi, f in enumerate(faces_sorted):
        for i in range(len(f)):
            edge_faces.setdefault(frozenset((f[i], f[(i + 1) % len(f)])), []).append(fi)
    # Islands bottom-up: by lowest vertex key, then by first face in face order.
    island_rank: dict = {}
    for fi, f in enumerate(faces_sorted):
        low = min(key(c) for c in f)
        isl = island_of[fi]
        if isl not in island_rank:
            island_rank[isl] = [low, fi]  # faces come in face order: fi is the island's first face
        else:
            island_rank[isl][0] = min(island_rank[isl][0], low)
    island_order = sorted(island_rank, key=lambda i: tuple(island_rank[i]))
    visited = [False] * len(faces_sorted)
    strips = []
    for isl in island_order:
        first_strip = True
        while True:
            seed = next(
                (fi for fi in range(len(faces_sorted)) if not visited[fi] and island_of[fi] == isl), None
            )
            if seed is None:
                break
            visited[seed] = True
            f = faces_sorted[seed]

            def across(u, w, isl=isl):
                for g in edge_faces.get(frozenset((u, w)), []):
                    if not visited[g] and island_of[g] == isl:
                        return g
                return None

            if mode == "tri" or len(f) == 3:
                strip = sorted(f, key=key)
                grow = mode == "tri"
                while grow:
                    u, w = strip[-2], strip[-1]
                    g = across(u, w)
                    if g is None:
                        break
                    visited[g] = True
                    strip.append(next(c for c in faces_sorted[g] if c not in (u, w)))
            else:
                i = min(range(4), key=lambda j: key(f[j]))
                forward = key(f[(i + 1) % 4]) < key(f[(i - 1) % 4])
                a, b, c, d = (f[(i + k) % 4] if forward else f[(i - k) % 4] for k in range(4))
                strip = [a, b, d, c]
                while True:
                    u, w = strip[-2], strip[-1]
                    g = across(u, w)
                    if g is None:
                        break
                    visited[g] = True
                    gf = faces_sorted[g]
                    if len(gf) == 3:
                        strip.append(next(c for c in gf if c not in (u, w)))
                        break
                    iu, iw = gf.index(u), gf.index(w)
                    p = next(gf[j] for j in ((iu - 1) % 4, (iu + 1) % 4) if gf[j] != w)
                    r = next(gf[j] for j in ((iw - 1) % 4, (iw + 1) % 4) if gf[j] != u)
                    strip.extend([p, r])
            strips.append((strip, isl, first_strip))
            first_strip = False
    return strips


def ref_encode(vertices, faces, mode="tri", face_island=None) -> list[int]:
    """§2.4 serialization of the reference strips."""
    tokens = [BOS]
    for strip, _isl, first_of_island in ref_strips(vertices, faces, mode, face_island):
        prev = None
        for cell in strip:
            c1, c2, c3 = codes(cell)
            if prev is None:
                marker = C1UV if (face_island is not None and first_of_island) else C1T
                tokens += [marker + c1, C2 + c2, C3 + c3]
            elif prev[0] == c1 and prev[1] == c2:
                tokens += [C3 + c3]
            elif prev[0] == c1:
                tokens += [C2 + c2, C3 + c3]
            else:
                tokens += [C1GEO + c1, C2 + c2, C3 + c3]
            prev = (c1, c2)
    return tokens + [EOS]


def ref_decode(tokens, mode="tri"):
    """Per-token state machine of SPEC §2.5 → (faces as tuples of (island, cell), strip of each face,
    island of each face, number of level tokens used)."""
    c1 = c2 = None
    c1_kind, fresh = None, False
    c1_pos = c2_pos = None
    used = set()
    strips: list[list] = []  # each: [island, [cells]]
    island = -1
    level_count = 0
    for pos, t in enumerate(tokens):
        if not isinstance(t, (int, np.integer)) or t < 0 or t >= VOCAB:
            continue
        if t == EOS:
            break
        if t in (BOS, PAD):
            continue
        level_count += 1
        if t < C2:
            c1, c1_kind, fresh, c1_pos, c2 = t % 64, t // 64, True, pos, None
        elif t < C3:
            if c1 is not None:
                c2, c2_pos = t - C2, pos
        elif c1 is not None and c2 is not None:
            cell = cells_from_codes(c1, c2, t - C3)
            used.update((pos, c1_pos, c2_pos))
            if not strips or (fresh and c1_kind == 2):
                island += 1
            if not strips or (fresh and c1_kind >= 1):
                strips.append([island, []])
            strips[-1][1].append(cell)
            fresh = False
    faces, face_strip, face_island = [], [], []
    for si, (isl, vs) in enumerate(strips):
        n = len(vs)
        if mode == "tri":
            cand = [
                ((vs[i + 1], vs[i], vs[i + 2]) if i % 2 else (vs[i], vs[i + 1], vs[i + 2]))
                for i in range(n - 2)
            ]
        else:
            cand = [(vs[i], vs[i + 1], vs[i + 3], vs[i + 2]) for i in range(0, n - 3, 2)]
            if n >= 3 and (n - 2) % 2 == 1:
                cand.append((vs[n - 3], vs[n - 2], vs[n - 1]))
        for f in cand:
            if len(set(f)) == len(f):
                faces.append(tuple((isl, c) for c in f))
                face_strip.append(si)
                face_island.append(isl)
    return faces, face_strip, face_island, level_count - len(used)


def cells_from_codes(c1, c2, c3):
    a = (c1 % 4, (c1 // 4) % 4, c1 // 16)
    b = (c2 % 8, (c2 // 8) % 8, c2 // 64)
    c = (c3 % 16, (c3 // 16) % 16, c3 // 256)
    return tuple(a[i] * 128 + b[i] * 16 + c[i] for i in range(3))


def compact(ids):
    """Renumber ids 0, 1, ... in sorted order of distinct values."""
    mapping = {v: i for i, v in enumerate(sorted(set(ids)))}
    return [mapping[v] for v in ids]
