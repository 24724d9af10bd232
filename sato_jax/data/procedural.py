"""Built-in procedural dataset: artist-like quad meshes with UV islands on natural seams.

Every family builds a closed, edge-manifold, consistently (outward) wound polygon mesh from
structured quad grids, triangle fans only where a pole or cap centre needs them, so the
edge flow looks like hand modelling (loops around cylinders, rings on lathes, grid caps on
extrusions). UV islands follow the seams an artist would cut: cube sides, caps vs. walls,
lathe bands, torus segments. Each island is one edge-connected set of faces.

Deterministic: ``generate(family, seed)`` is a pure function of its arguments. Face
counts: both the polygon count and the fan-triangulated count lie in
[MIN_FACES, MAX_FACES] for every family and seed.

Over ~300 lines on purpose: twelve small family builders over the shared building blocks of
:mod:`sato_jax.data.primitives`; one module per family would be twelve near-empty files. The
preview picture lives in :mod:`sato_jax.data.preview`; ``python -m sato_jax.data.procedural
--preview families.png`` draws it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from sato_jax.data.primitives import (
    Piece,
    assemble_pieces,
    axis_coords,
    box_sides,
    extrude_cells,
    flip_winding,
    mesh_from_assembled,
    prism,
    quad_grid,
    ring_points,
    round_box,
    staircase,
    torus_grid,
    triangle_fan,
    tube,
)
from sato_jax.mesh import Mesh

MIN_FACES = 100
MAX_FACES = 3000


# ----------------------------------------------------------------------------- families
def _rounded_box(rng: np.random.Generator) -> list[Piece]:
    halves = rng.uniform(0.2, 0.6, 3)
    radius = rng.uniform(0.05, 0.3) * halves.min()
    n_bevel = int(rng.integers(1, 4))
    cell = rng.uniform(0.08, 0.25)
    coords = [axis_coords(h, radius, n_bevel, max(1, int(round(2 * h / cell)))) for h in halves]
    pieces = box_sides(coords, halves, 0)
    return [(round_box(v, halves, radius), f, label) for v, f, label in pieces]


def _quad_sphere(rng: np.random.Generator) -> list[Piece]:
    n = int(rng.integers(5, 15))
    radii = rng.uniform(0.3, 0.6, 3)
    t = np.tan(np.linspace(-np.pi / 4, np.pi / 4, n + 1))  # equal-angle cube map
    pieces = box_sides([t, t, t], np.ones(3), 0)
    return [(v / np.linalg.norm(v, axis=1, keepdims=True) * radii, f, label) for v, f, label in pieces]


def _uv_sphere(rng: np.random.Generator) -> list[Piece]:
    n_around = int(rng.integers(8, 33))
    n_rings = 2 * int(rng.integers(3, 12))  # even: the equator is a ring (hemisphere seam)
    radii = np.array([1.0, 1.0, rng.uniform(0.6, 1.4)]) * rng.uniform(0.3, 0.6)
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_rings + 1)[1:-1]
    ring = lambda phi: ring_points(np.full(n_around, np.cos(phi)), np.sin(phi))  # noqa: E731
    half = len(lat) // 2
    pieces: list[Piece] = []
    for label, band in ((0, lat[: half + 1]), (1, lat[half:])):
        v, f = quad_grid(np.stack([ring(p) for p in band]) * radii, wrap_u=True)
        pieces.append((v, f, label))
    pieces.append((*triangle_fan(ring(lat[0]) * radii, np.array([0, 0, -radii[2]]), upward=False), 0))
    pieces.append((*triangle_fan(ring(lat[-1]) * radii, np.array([0, 0, radii[2]]), upward=True), 1))
    return pieces


def _cylinder(rng: np.random.Generator) -> list[Piece]:
    n_around = int(rng.integers(8, 41))
    radius, height = rng.uniform(0.2, 0.5), rng.uniform(0.3, 1.2)
    outline = ring_points(np.full(n_around, radius), 0.0)[:, :2]
    return prism(outline, height, int(rng.integers(1, 13)), int(rng.integers(0, 4)), 0)


def _gear(rng: np.random.Generator) -> list[Piece]:
    teeth = int(rng.integers(6, 17))
    radius, depth = rng.uniform(0.3, 0.5), rng.uniform(0.08, 0.2)
    # Trapezoid teeth: two samples on the tip, two in the root.
    profile = np.tile(np.array([1.0, 1.0, 0.0, 0.0]), teeth)
    radii = radius * (1.0 - depth + depth * profile)
    outline = ring_points(radii, 0.0)[:, :2]
    height = rng.uniform(0.08, 0.3)
    return prism(outline, height, int(rng.integers(1, 4)), int(rng.integers(1, 4)), 0)


def _tube(rng: np.random.Generator) -> list[Piece]:
    n_around = int(rng.integers(12, 41))
    n_height = int(rng.integers(1, 11))
    n_rim = int(rng.integers(1, 4))
    outer = rng.uniform(0.3, 0.5)
    inner = outer * rng.uniform(0.5, 0.9)
    height = rng.uniform(0.3, 1.2)
    return tube(n_around, outer, inner, height, n_height, n_rim)


def _torus(rng: np.random.Generator) -> list[Piece]:
    segments = int(rng.choice([1, 2, 4]))
    n_major = segments * int(rng.integers(12 // segments + 1, 49 // segments))
    n_minor = int(rng.integers(6, 25))
    major = rng.uniform(0.3, 0.45)
    minor = major * rng.uniform(0.15, 0.5)
    v, f = torus_grid(n_major, n_minor, major, minor)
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
    v_top, f_top = quad_grid(top)
    v_bot, f_bot = quad_grid(bottom)
    pieces: list[Piece] = [(v_top, f_top, 0), (v_bot, flip_winding(f_bot), 1)]
    n_rows = int(rng.integers(1, 3))
    walls = [top[0], top[-1], top[:, 0], top[:, -1]]
    for label, (edge, outward_flip) in enumerate(zip(walls, (False, True, True, False)), start=2):
        s = np.linspace(0.0, 1.0, n_rows + 1)[:, None, None]
        floor = edge * np.array([1.0, 1.0, 0.0])
        v, f = quad_grid(floor + s * (edge - floor))  # rows bottom → top
        pieces.append((v, flip_winding(f) if outward_flip else f, label))
    return pieces


_POLYOMINOES = {
    "L": ["#..", "#..", "###"],
    "T": ["###", ".#.", ".#."],
    "U": ["#.#", "#.#", "###"],
    "plus": [".#.", "###", ".#."],
    "H": ["#.#", "###", "#.#"],
    "Z": ["##.", ".#.", ".##"],
}


def _extrusion(rng: np.random.Generator) -> list[Piece]:
    name = sorted(_POLYOMINOES)[int(rng.integers(len(_POLYOMINOES)))]
    cells = np.array([[ch == "#" for ch in row] for row in _POLYOMINOES[name]])
    if rng.random() < 0.5:
        cells = cells.T
    return extrude_cells(cells, 0.3, int(rng.integers(2, 6)), rng.uniform(0.1, 0.6), int(rng.integers(1, 5)))


def _stairs(rng: np.random.Generator) -> list[Piece]:
    steps = int(rng.integers(3, 9))
    return staircase(steps, int(rng.integers(1, 4)), rng.uniform(0.4, 1.0), int(rng.integers(2, 7)))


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
    rings = np.stack([ring_points(np.full(n_around, r), zz) for r, zz in zip(radius, z)])
    v, f = quad_grid(rings, wrap_u=True)
    row = np.arange(len(f)) // n_around
    band = np.searchsorted(np.asarray(bands), row, side="right")
    pieces: list[Piece] = [(v, f[band == b], int(b)) for b in range(len(bands) + 1)]
    pieces.append((*triangle_fan(rings[0], np.array([0.0, 0.0, 0.0]), upward=False), 0))
    pieces.append((*triangle_fan(rings[-1], np.array([0.0, 0.0, height]), upward=True), len(bands)))
    return pieces


def _table(rng: np.random.Generator) -> list[Piece]:
    """A bevelled table top on four bevelled legs: 5 closed components (legs sink into the top)."""
    top_halves = np.array([rng.uniform(0.4, 0.6), rng.uniform(0.25, 0.5), rng.uniform(0.03, 0.06)])
    leg_h = rng.uniform(0.3, 0.6)
    leg_half = rng.uniform(0.02, 0.05)
    pieces: list[Piece] = []

    def box(center, halves, n_bevel, cell, label0):
        radius = 0.3 * halves.min()
        coords = [axis_coords(h, radius, n_bevel, max(1, int(round(2 * h / cell)))) for h in halves]
        for v, f, label in box_sides(coords, halves, label0):
            pieces.append((round_box(v, halves, radius) + center, f, label))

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
        vertices, faces, labels = assemble_pieces(_FAMILY_BUILDERS[family](rng))
        if _within_bounds(faces):
            break
    else:  # pragma: no cover - a family whose parameter ranges miss the budget is a bug
        raise RuntimeError(
            f"procedural family {family!r} found no mesh within [{MIN_FACES}, {MAX_FACES}] faces"
        )
    return mesh_from_assembled(vertices, faces, labels, quad=quad)


def procedural_mesh(index: int, *, seed: int, families: Sequence[str] = (), quad: bool = True) -> Mesh:
    """Mesh ``index`` of the built-in dataset: family ``families[index % len]`` (all when empty)."""
    names = tuple(families) or FAMILIES
    return generate(names[index % len(names)], (seed, index), quad=quad)
