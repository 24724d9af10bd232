"""Built-in procedural dataset: artist-like quad meshes with UV islands on natural seams.

Every family builds a closed, edge-manifold, consistently (outward) wound polygon mesh from
structured quad grids, triangle fans only where a pole or cap centre needs them, so the
edge flow looks like hand modelling (loops around cylinders, rings on lathes, grid caps on
extrusions). UV islands follow the seams an artist would cut: cube sides, caps vs. walls,
lathe bands, torus segments. Each island is one edge-connected set of faces.

Deterministic: ``generate(family, seed)`` is a pure function of its arguments. Face
counts: both the polygon count and the fan-triangulated count lie in
[MIN_FACES, MAX_FACES] for every family and seed.

Over ~300 lines on purpose: twelve small family builders that share the grid / lathe / cap
helpers above them; split per family they would each import the same private helpers.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from sato_jax.mesh import Mesh, face_components, triangulate_faces

MIN_FACES = 100
MAX_FACES = 3000

# A piece: (vertices (n, 3) float64, faces (f, 4) int64 -1-padded, island label int).
Piece = tuple[np.ndarray, np.ndarray, int]


# ----------------------------------------------------------------------------- primitives
def _grid(points: np.ndarray, wrap_u: bool = False, wrap_v: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Quad grid over ``points`` (rows, cols, 3): row index v, column index u.

    Face (j, i) = (p[j, i], p[j, i+1], p[j+1, i+1], p[j+1, i]); its normal points along
    d/du × d/dv. Returns (vertices (rows*cols, 3), faces (F, 4) int64).
    """
    rows, cols = points.shape[:2]
    idx = np.arange(rows * cols).reshape(rows, cols)
    if wrap_u:
        idx = np.concatenate([idx, idx[:, :1]], axis=1)
    if wrap_v:
        idx = np.concatenate([idx, idx[:1]], axis=0)
    a, b = idx[:-1, :-1], idx[:-1, 1:]
    c, d = idx[1:, 1:], idx[1:, :-1]
    faces = np.stack([a, b, c, d], axis=-1).reshape(-1, 4)
    return points.reshape(-1, 3).astype(np.float64), faces.astype(np.int64)


def _fan(ring: np.ndarray, apex: np.ndarray, upward: bool) -> tuple[np.ndarray, np.ndarray]:
    """Closed triangle fan from a ring (n, 3) (ordered counter-clockwise about +z) to an apex.

    ``upward``: normal has a +z component (a cap on top) else -z. Returns (vertices, faces).
    """
    n = len(ring)
    verts = np.concatenate([ring, apex[None]], axis=0)
    i = np.arange(n)
    j = (i + 1) % n
    apex_idx = np.full(n, n)
    tris = np.stack([i, j, apex_idx], axis=1) if upward else np.stack([j, i, apex_idx], axis=1)
    faces = np.concatenate([tris, -np.ones((n, 1), np.int64)], axis=1)
    return verts, faces


def _flip(faces: np.ndarray) -> np.ndarray:
    """Reverse winding of -1-padded (F, 4) faces."""
    out = faces.copy()
    quad = faces[:, 3] >= 0
    out[quad] = faces[quad][:, ::-1]
    out[~quad, :3] = faces[~quad][:, 2::-1]
    return out


def _assemble(pieces: Sequence[Piece]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenate pieces, then weld vertices with equal positions (shared seams).

    Returns (vertices (N, 3) float64, faces (F, 4) int64, face_label (F,) int64).
    """
    verts, faces, labels, offset = [], [], [], 0
    for v, f, label in pieces:
        verts.append(v)
        faces.append(np.where(f >= 0, f + offset, -1))
        labels.append(np.full(len(f), label, np.int64))
        offset += len(v)
    verts, faces, labels = np.concatenate(verts), np.concatenate(faces), np.concatenate(labels)
    # Seams are built from the same formulas on both sides, so positions agree to ~1 ulp.
    scale = max(float(np.abs(verts).max()), 1e-12)
    keys = np.round(verts / scale * 1e9).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    welded = verts[first]
    faces = np.where(faces >= 0, inverse[np.maximum(faces, 0)], -1)
    return welded, faces, labels


def _islands_as_components(faces: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Split every label into its edge-connected face sets (ids numbered by first face)."""
    # Corner ids offset per label, so faces of different labels never share an edge.
    split = np.where(faces >= 0, faces + labels[:, None] * (int(faces.max()) + 1), -1)
    return face_components(split, "edge")


def _ring(radii: np.ndarray, z: float, phase: float = 0.0) -> np.ndarray:
    """(n, 3) ring at height z with per-angle radii (n,), counter-clockwise about +z."""
    theta = phase + 2 * np.pi * np.arange(len(radii)) / len(radii)
    return np.stack([radii * np.cos(theta), radii * np.sin(theta), np.full(len(radii), z)], axis=1)


def _cap(outline: np.ndarray, z: float, rings: int, upward: bool, label: int) -> list[Piece]:
    """A star-shaped cap: ``rings`` concentric quad rings scaled from ``outline`` (n, 2), then a fan."""
    scales = np.linspace(1.0, 0.0, rings + 2)[:-1]  # outer ring first, centre excluded
    pts = np.stack([np.concatenate([outline * s, np.full((len(outline), 1), z)], 1) for s in scales])
    pieces = []
    if rings > 0:
        v, f = _grid(pts, wrap_u=True)  # u counter-clockwise, v inward → normal +z
        pieces.append((v, f if upward else _flip(f), label))
    v, f = _fan(pts[-1], np.array([0.0, 0.0, z]), upward)
    pieces.append((v, f, label))
    return pieces


def _prism(outline: np.ndarray, height: float, n_height: int, cap_rings: int, label0: int) -> list[Piece]:
    """Vertical prism over a star-shaped (n, 2) counter-clockwise outline: wall + two caps."""
    z = np.linspace(0.0, height, n_height + 1)
    wall = np.stack([np.concatenate([outline, np.full((len(outline), 1), zj)], 1) for zj in z])
    v, f = _grid(wall, wrap_u=True)  # u ccw, v up → outward
    return [
        (v, f, label0),
        *_cap(outline, height, cap_rings, True, label0 + 1),
        *_cap(outline, 0.0, cap_rings, False, label0 + 2),
    ]


def _axis_coords(half: float, bevel: float, n_bevel: int, n_flat: int) -> np.ndarray:
    """Grid coordinates along one box axis, denser inside the bevel zones at both ends."""
    if bevel <= 0 or n_bevel == 0:
        return np.linspace(-half, half, n_flat + 1)
    lo = np.linspace(-half, -half + bevel, n_bevel + 1)[:-1]
    mid = np.linspace(-half + bevel, half - bevel, n_flat + 1)
    hi = np.linspace(half - bevel, half, n_bevel + 1)[1:]
    return np.concatenate([lo, mid, hi])


def _box_sides(coords: Sequence[np.ndarray], halves: np.ndarray, label0: int) -> list[Piece]:
    """Six grid faces of an axis-aligned box (outward), one label per side."""
    pieces = []
    for axis in range(3):
        b, c = (axis + 1) % 3, (axis + 2) % 3
        for k, sign in enumerate((1.0, -1.0)):
            # u along b, v along c gives normal +axis; swap for the negative side.
            ub, vc = (b, c) if sign > 0 else (c, b)
            uu, vv = np.meshgrid(coords[ub], coords[vc])
            pts = np.zeros(uu.shape + (3,))
            pts[..., ub], pts[..., vc] = uu, vv
            pts[..., axis] = sign * halves[axis]
            v, f = _grid(pts)
            pieces.append((v, f, label0 + 2 * axis + k))
    return pieces


def _round_box(verts: np.ndarray, halves: np.ndarray, radius: float) -> np.ndarray:
    """Project box-surface points onto the rounded box with corner/edge radius ``radius``."""
    inner = np.clip(verts, -(halves - radius), halves - radius)
    d = verts - inner
    return inner + radius * d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


# ----------------------------------------------------------------------------- families
def _rounded_box(rng: np.random.Generator) -> list[Piece]:
    halves = rng.uniform(0.2, 0.6, 3)
    radius = rng.uniform(0.05, 0.3) * halves.min()
    n_bevel = int(rng.integers(1, 4))
    cell = rng.uniform(0.08, 0.25)
    coords = [_axis_coords(h, radius, n_bevel, max(1, int(round(2 * h / cell)))) for h in halves]
    pieces = _box_sides(coords, halves, 0)
    return [(_round_box(v, halves, radius), f, label) for v, f, label in pieces]


def _quad_sphere(rng: np.random.Generator) -> list[Piece]:
    n = int(rng.integers(5, 15))
    radii = rng.uniform(0.3, 0.6, 3)
    t = np.tan(np.linspace(-np.pi / 4, np.pi / 4, n + 1))  # equal-angle cube map
    pieces = _box_sides([t, t, t], np.ones(3), 0)
    return [(v / np.linalg.norm(v, axis=1, keepdims=True) * radii, f, label) for v, f, label in pieces]


def _uv_sphere(rng: np.random.Generator) -> list[Piece]:
    n_around = int(rng.integers(8, 33))
    n_rings = 2 * int(rng.integers(3, 12))  # even: the equator is a ring (hemisphere seam)
    radii = np.array([1.0, 1.0, rng.uniform(0.6, 1.4)]) * rng.uniform(0.3, 0.6)
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_rings + 1)[1:-1]
    ring = lambda phi: _ring(np.full(n_around, np.cos(phi)), np.sin(phi))  # noqa: E731
    half = len(lat) // 2
    pieces: list[Piece] = []
    for label, band in ((0, lat[: half + 1]), (1, lat[half:])):
        v, f = _grid(np.stack([ring(p) for p in band]) * radii, wrap_u=True)
        pieces.append((v, f, label))
    pieces.append((*_fan(ring(lat[0]) * radii, np.array([0, 0, -radii[2]]), upward=False), 0))
    pieces.append((*_fan(ring(lat[-1]) * radii, np.array([0, 0, radii[2]]), upward=True), 1))
    return pieces


def _cylinder(rng: np.random.Generator) -> list[Piece]:
    n_around = int(rng.integers(8, 41))
    radius, height = rng.uniform(0.2, 0.5), rng.uniform(0.3, 1.2)
    outline = _ring(np.full(n_around, radius), 0.0)[:, :2]
    return _prism(outline, height, int(rng.integers(1, 13)), int(rng.integers(0, 4)), 0)


def _gear(rng: np.random.Generator) -> list[Piece]:
    teeth = int(rng.integers(6, 17))
    radius, depth = rng.uniform(0.3, 0.5), rng.uniform(0.08, 0.2)
    # Trapezoid teeth: two samples on the tip, two in the root.
    profile = np.tile(np.array([1.0, 1.0, 0.0, 0.0]), teeth)
    radii = radius * (1.0 - depth + depth * profile)
    outline = _ring(radii, 0.0)[:, :2]
    height = rng.uniform(0.08, 0.3)
    return _prism(outline, height, int(rng.integers(1, 4)), int(rng.integers(1, 4)), 0)


def _tube(rng: np.random.Generator) -> list[Piece]:
    n_around = int(rng.integers(12, 41))
    n_height = int(rng.integers(1, 11))
    n_rim = int(rng.integers(1, 4))
    outer = rng.uniform(0.3, 0.5)
    inner = outer * rng.uniform(0.5, 0.9)
    height = rng.uniform(0.3, 1.2)
    z = np.linspace(0.0, height, n_height + 1)
    unit = _ring(np.ones(n_around), 0.0)
    lift = lambda r, zz: unit * r + np.array([0.0, 0.0, zz])  # noqa: E731
    v_out, f_out = _grid(np.stack([lift(outer, zz) for zz in z]), wrap_u=True)
    v_in, f_in = _grid(np.stack([lift(inner, zz) for zz in z]), wrap_u=True)
    r = np.linspace(outer, inner, n_rim + 1)
    v_top, f_top = _grid(np.stack([lift(rr, height) for rr in r]), wrap_u=True)  # u ccw, v inward: +z
    v_bot, f_bot = _grid(np.stack([lift(rr, 0.0) for rr in r]), wrap_u=True)
    return [(v_out, f_out, 0), (v_in, _flip(f_in), 1), (v_top, f_top, 2), (v_bot, _flip(f_bot), 3)]


def _torus(rng: np.random.Generator) -> list[Piece]:
    segments = int(rng.choice([1, 2, 4]))
    n_major = segments * int(rng.integers(12 // segments + 1, 49 // segments))
    n_minor = int(rng.integers(6, 25))
    major = rng.uniform(0.3, 0.45)
    minor = major * rng.uniform(0.15, 0.5)
    theta = 2 * np.pi * np.arange(n_major) / n_major
    phi = 2 * np.pi * np.arange(n_minor) / n_minor
    th, ph = np.meshgrid(theta, phi)  # rows: minor angle (v), cols: major angle (u)
    rad = major + minor * np.cos(ph)
    pts = np.stack([rad * np.cos(th), rad * np.sin(th), minor * np.sin(ph)], axis=-1)
    v, f = _grid(pts, wrap_u=True, wrap_v=True)  # d/du ccw × d/dv (up on the outside) → outward
    column = np.arange(len(f)) % n_major
    seg = column * segments // n_major
    return [(v, f[seg == s], s) for s in range(segments)]


def _terrain(rng: np.random.Generator) -> list[Piece]:
    nx, ny = int(rng.integers(8, 25)), int(rng.integers(8, 25))
    sx, sy = rng.uniform(0.6, 1.0), rng.uniform(0.6, 1.0)
    base = rng.uniform(0.08, 0.2)
    x = np.linspace(-sx / 2, sx / 2, nx + 1)
    y = np.linspace(-sy / 2, sy / 2, ny + 1)
    xx, yy = np.meshgrid(x, y)
    height = np.full_like(xx, base)
    for _ in range(int(rng.integers(2, 6))):  # smooth relief: a few Gaussian bumps / dents
        cx, cy = rng.uniform(-sx / 2, sx / 2), rng.uniform(-sy / 2, sy / 2)
        amp, width = rng.uniform(-0.5, 1.0) * base, rng.uniform(0.1, 0.3)
        height += amp * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * width**2))
    height = np.maximum(height, 0.2 * base)
    top = np.stack([xx, yy, height], axis=-1)
    bottom = np.stack([xx, yy, np.zeros_like(xx)], axis=-1)
    v_top, f_top = _grid(top)
    v_bot, f_bot = _grid(bottom)
    pieces: list[Piece] = [(v_top, f_top, 0), (v_bot, _flip(f_bot), 1)]
    n_rows = int(rng.integers(1, 3))
    walls = [top[0], top[-1], top[:, 0], top[:, -1]]
    for label, (edge, outward_flip) in enumerate(zip(walls, (False, True, True, False)), start=2):
        s = np.linspace(0.0, 1.0, n_rows + 1)[:, None, None]
        floor = edge * np.array([1.0, 1.0, 0.0])
        v, f = _grid(floor + s * (edge - floor))  # rows bottom → top
        pieces.append((v, _flip(f) if outward_flip else f, label))
    return pieces


_POLYOMINOES = {
    "L": ["#..", "#..", "###"],
    "T": ["###", ".#.", ".#."],
    "U": ["#.#", "#.#", "###"],
    "plus": [".#.", "###", ".#."],
    "H": ["#.#", "###", "#.#"],
    "Z": ["##.", ".#.", ".##"],
}


def _extrude_cells(cells: np.ndarray, cell: float, sub: int, depth: float, n_depth: int) -> list[Piece]:
    """Extrude an occupancy grid (rows, cols) bool along +z; caps gridded per cell.

    Labels: 0 top cap, 1 bottom cap, 2..5 walls by facing direction (-x, +x, -y, +y).
    """
    pieces: list[Piece] = []
    t = np.linspace(0.0, 1.0, sub + 1)
    uu, vv = np.meshgrid(t, t)
    for r, c in zip(*np.nonzero(cells)):
        x0, y0 = c * cell, -r * cell  # row 0 at the top of the drawing
        base = np.stack([x0 + uu * cell, y0 - cell + vv * cell], axis=-1)
        for z, label, flip in ((depth, 0, False), (0.0, 1, True)):
            v, f = _grid(np.concatenate([base, np.full(base.shape[:2] + (1,), z)], axis=-1))
            pieces.append((v, _flip(f) if flip else f, label))
    padded = np.pad(cells, 1)
    zs = np.linspace(0.0, depth, n_depth + 1)
    # A wall wherever an occupied cell meets an empty one; walk each edge so the normal faces out.
    for dr, dc, label in ((0, -1, 2), (0, 1, 3), (1, 0, 4), (-1, 0, 5)):
        nb = padded[1 + dr : padded.shape[0] - 1 + dr, 1 + dc : padded.shape[1] - 1 + dc]
        for r, c in zip(*np.nonzero(cells & ~nb)):
            x0, y0 = c * cell, -r * cell
            corners = {  # edge endpoints ordered so (along-edge) × (+z) points outward
                2: ((x0, y0), (x0, y0 - cell)),
                3: ((x0 + cell, y0 - cell), (x0 + cell, y0)),
                4: ((x0, y0 - cell), (x0 + cell, y0 - cell)),
                5: ((x0 + cell, y0), (x0, y0)),
            }[label]
            p0, p1 = np.array(corners[0]), np.array(corners[1])
            line = p0 + t[:, None] * (p1 - p0)
            pts = np.stack([np.concatenate([line, np.full((sub + 1, 1), z)], 1) for z in zs])
            v, f = _grid(pts)
            pieces.append((v, f, label))
    return pieces


def _extrusion(rng: np.random.Generator) -> list[Piece]:
    name = sorted(_POLYOMINOES)[int(rng.integers(len(_POLYOMINOES)))]
    cells = np.array([[ch == "#" for ch in row] for row in _POLYOMINOES[name]])
    if rng.random() < 0.5:
        cells = cells.T
    return _extrude_cells(cells, 0.3, int(rng.integers(2, 6)), rng.uniform(0.1, 0.6), int(rng.integers(1, 5)))


def _stairs(rng: np.random.Generator) -> list[Piece]:
    steps = int(rng.integers(3, 9))
    cells = np.arange(steps)[None, :] >= (steps - 1 - np.arange(steps))[:, None]  # staircase profile
    pieces = _extrude_cells(
        cells, 1.0 / steps, int(rng.integers(1, 4)), rng.uniform(0.4, 1.0), int(rng.integers(2, 7))
    )
    # Profile drawn in (x, y), extruded along z → stand it up: (x, y, z) → (z, x, y), a rotation.
    return [(v[:, [2, 0, 1]], f, label) for v, f, label in pieces]


def _lathe(rng: np.random.Generator) -> list[Piece]:
    """Solid of revolution (vase / bottle / goblet / capsule) from a smooth random profile."""
    n_around = int(rng.integers(12, 33))
    n_profile = int(rng.integers(8, 31))
    height = rng.uniform(0.6, 1.2)
    knots = rng.uniform(0.1, 0.45, 5)
    t = np.linspace(0.0, 1.0, n_profile + 2)[1:-1]
    # Radius: a smooth interpolation of the knots, tapered to zero at both poles.
    radius = np.interp(t, np.linspace(0, 1, len(knots)), knots) * np.sin(np.pi * t) ** 0.5
    z = t * height
    bands = np.sort(rng.choice(np.arange(2, n_profile - 1), size=2, replace=False)) if n_profile > 5 else []
    rings = np.stack([_ring(np.full(n_around, r), zz) for r, zz in zip(radius, z)])
    v, f = _grid(rings, wrap_u=True)
    row = np.arange(len(f)) // n_around
    band = np.searchsorted(np.asarray(bands), row, side="right")
    pieces: list[Piece] = [(v, f[band == b], int(b)) for b in range(len(bands) + 1)]
    pieces.append((*_fan(rings[0], np.array([0.0, 0.0, 0.0]), upward=False), 0))
    pieces.append((*_fan(rings[-1], np.array([0.0, 0.0, height]), upward=True), len(bands)))
    return pieces


def _table(rng: np.random.Generator) -> list[Piece]:
    """A bevelled table top on four bevelled legs: 5 closed components (legs sink into the top)."""
    top_halves = np.array([rng.uniform(0.4, 0.6), rng.uniform(0.25, 0.5), rng.uniform(0.03, 0.06)])
    leg_h = rng.uniform(0.3, 0.6)
    leg_half = rng.uniform(0.02, 0.05)
    pieces: list[Piece] = []

    def box(center, halves, n_bevel, cell, label0):
        radius = 0.3 * halves.min()
        coords = [_axis_coords(h, radius, n_bevel, max(1, int(round(2 * h / cell)))) for h in halves]
        for v, f, label in _box_sides(coords, halves, label0):
            pieces.append((_round_box(v, halves, radius) + center, f, label))

    box(np.array([0.0, 0.0, leg_h + top_halves[2]]), top_halves, 1, rng.uniform(0.05, 0.15), 0)
    inset = rng.uniform(0.1, 0.3)
    for k, (sx, sy) in enumerate(((-1, -1), (1, -1), (1, 1), (-1, 1))):
        center = np.array([sx * top_halves[0] * (1 - inset), sy * top_halves[1] * (1 - inset), 0.0])
        center[2] = (leg_h + top_halves[2]) / 2  # leg top ends inside the table top
        halves = np.array([leg_half, leg_half, (leg_h + top_halves[2]) / 2])
        box(center, halves, 1, 0.08, 6 * (k + 1))
    return pieces


_FAMILY_BUILDERS: dict[str, Callable[[np.random.Generator], list[Piece]]] = {
    "rounded_box": _rounded_box,
    "quad_sphere": _quad_sphere,
    "uv_sphere": _uv_sphere,
    "cylinder": _cylinder,
    "gear": _gear,
    "tube": _tube,
    "torus": _torus,
    "terrain": _terrain,
    "extrusion": _extrusion,
    "stairs": _stairs,
    "lathe": _lathe,
    "table": _table,
}
FAMILIES: tuple[str, ...] = tuple(_FAMILY_BUILDERS)


# ----------------------------------------------------------------------------- public API
def _within_bounds(faces: np.ndarray) -> bool:
    num_tris = len(faces) + int((faces[:, 3] >= 0).sum())
    return MIN_FACES <= len(faces) <= MAX_FACES and MIN_FACES <= num_tris <= MAX_FACES


def generate(family: str, seed: int | Sequence[int], *, quad: bool = True) -> Mesh:
    """One procedural mesh.

    family: one of :data:`FAMILIES`. seed: an int or a sequence of ints (NumPy SeedSequence
    entropy). quad=False returns the fan-triangulated mesh (same vertices, island per triangle).
    Returns a :class:`Mesh`: vertices (N, 3) float64 (z up), faces (F, 4) int64 (-1 in the last
    column for triangles), face_island (F,) int64 dense ids 0..K-1, each an edge-connected set.
    """
    if family not in _FAMILY_BUILDERS:
        raise ValueError(f"unknown procedural family {family!r}; known: {', '.join(FAMILIES)}")
    entropy = [int(seed)] if np.isscalar(seed) else [int(s) for s in seed]
    rng = np.random.default_rng([*entropy, FAMILIES.index(family)])
    # Parameters are drawn at random; the rare draw outside the face budget is redrawn
    # (deterministically: the generator's stream continues).
    for _ in range(200):
        vertices, faces, labels = _assemble(_FAMILY_BUILDERS[family](rng))
        if _within_bounds(faces):
            break
    else:  # pragma: no cover - a family whose parameter ranges miss the budget is a bug
        raise RuntimeError(
            f"procedural family {family!r} found no mesh within [{MIN_FACES}, {MAX_FACES}] faces"
        )
    return _finish(vertices, faces, labels, quad)


def _finish(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray, quad: bool) -> Mesh:
    """Islands as edge-connected components per label; fan-triangulated when ``quad`` is False."""
    island = _islands_as_components(faces, labels)
    if not quad:
        tris, src = triangulate_faces(faces)
        faces = np.concatenate([tris, -np.ones((len(tris), 1), np.int64)], axis=1)
        island = island[src]
    return Mesh(vertices=vertices, faces=faces, face_island=island)


def mesh_from_pieces(pieces: Sequence[Piece], *, quad: bool = True) -> Mesh:
    """A :class:`Mesh` from builder pieces: seams welded, one island per edge-connected label set.

    The family builders here and in :mod:`sato_jax.data.parametric` end in this one step.
    """
    return _finish(*_assemble(pieces), quad)


def procedural_mesh(index: int, *, seed: int, families: Sequence[str] = (), quad: bool = True) -> Mesh:
    """Mesh ``index`` of the built-in dataset: family ``families[index % len]`` (all when empty)."""
    names = tuple(families) or FAMILIES
    return generate(names[index % len(names)], (seed, index), quad=quad)


def render_preview(path: str, *, seed: int = 3, quad: bool = True) -> None:
    """Save a 3×4 grid picture of one mesh per family, faces coloured by UV island (matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    cols = 4
    rows = -(-len(FAMILIES) // cols)
    fig = plt.figure(figsize=(4 * cols, 4 * rows))
    cmap = plt.get_cmap("tab20")
    for k, family in enumerate(FAMILIES):
        mesh = generate(family, seed, quad=quad)
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        polys = [mesh.vertices[row[row >= 0]] for row in mesh.faces]
        colours = [cmap(i % 20) for i in mesh.face_island]
        ax.add_collection3d(Poly3DCollection(polys, facecolors=colours, edgecolors="k", linewidths=0.2))
        lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
        centre, half = (lo + hi) / 2, (hi - lo).max() / 2
        for axis, c in zip("xyz", centre):
            getattr(ax, f"set_{axis}lim")(c - half, c + half)
        ax.set_title(f"{family}: {mesh.num_faces} faces, {mesh.face_island.max() + 1} islands")
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=60)
    plt.close(fig)
    from PIL import Image

    with Image.open(path) as img:  # a 64-colour palette keeps the picture small enough for a repo
        img.convert("RGB").quantize(64).save(path, optimize=True)


def main(argv: Sequence[str] | None = None) -> None:
    import argparse

    p = argparse.ArgumentParser(
        prog="python -m sato_jax.data.procedural",
        description="Preview the built-in procedural mesh families.",
    )
    p.add_argument(
        "--preview", required=True, help="output PNG path (one mesh per family, coloured by UV island)"
    )
    p.add_argument("--seed", type=int, default=3, help="mesh seed of every family")
    p.add_argument(
        "--tri", action="store_true", help="show the triangulated variant instead of the quad mesh"
    )
    args = p.parse_args(argv)
    render_preview(args.preview, seed=args.seed, quad=not args.tri)
    print(args.preview)


if __name__ == "__main__":
    main()
