"""Geometric building blocks of the built-in meshes: quad grids, triangle fans, rings, caps, prisms,
tubes, tori, bevelled boxes, extruded cell profiles and staircases, each a list of pieces, and the
one step that welds pieces into a :class:`Mesh` with UV islands. Shared by the procedural families
(:mod:`sato_jax.data.procedural`) and the parametric ones (:mod:`sato_jax.data.parametric`).

A piece is (vertices (n, 3) float64, faces (f, 4) int64 -1-padded, island label int). Every builder
winds its faces outward (normal along d/du x d/dv of its grid), so closed assemblies of pieces are
consistently oriented; seams are built from the same formulas on both sides and welded by position.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sato_jax.mesh import Mesh, face_components, triangulate_faces

# A piece: (vertices (n, 3) float64, faces (f, 4) int64 -1-padded, island label int).
Piece = tuple[np.ndarray, np.ndarray, int]


# ----------------------------------------------------------------------------- builders
def quad_grid(
    points: np.ndarray, wrap_u: bool = False, wrap_v: bool = False
) -> tuple[np.ndarray, np.ndarray]:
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


def triangle_fan(ring: np.ndarray, apex: np.ndarray, upward: bool) -> tuple[np.ndarray, np.ndarray]:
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


def flip_winding(faces: np.ndarray) -> np.ndarray:
    """Reverse winding of -1-padded (F, 4) faces."""
    out = faces.copy()
    quad = faces[:, 3] >= 0
    out[quad] = faces[quad][:, ::-1]
    out[~quad, :3] = faces[~quad][:, 2::-1]
    return out


def ring_points(radii: np.ndarray, z: float, phase: float = 0.0) -> np.ndarray:
    """(n, 3) ring at height z with per-angle radii (n,), counter-clockwise about +z."""
    theta = phase + 2 * np.pi * np.arange(len(radii)) / len(radii)
    return np.stack([radii * np.cos(theta), radii * np.sin(theta), np.full(len(radii), z)], axis=1)


def cap(outline: np.ndarray, z: float, rings: int, upward: bool, label: int) -> list[Piece]:
    """A star-shaped cap: ``rings`` concentric quad rings scaled from ``outline`` (n, 2), then a fan."""
    scales = np.linspace(1.0, 0.0, rings + 2)[:-1]  # outer ring first, centre excluded
    pts = np.stack([np.concatenate([outline * s, np.full((len(outline), 1), z)], 1) for s in scales])
    pieces = []
    if rings > 0:
        v, f = quad_grid(pts, wrap_u=True)  # u counter-clockwise, v inward → normal +z
        pieces.append((v, f if upward else flip_winding(f), label))
    v, f = triangle_fan(pts[-1], np.array([0.0, 0.0, z]), upward)
    pieces.append((v, f, label))
    return pieces


def prism(outline: np.ndarray, height: float, n_height: int, cap_rings: int, label0: int) -> list[Piece]:
    """Vertical prism over a star-shaped (n, 2) counter-clockwise outline: wall + two caps."""
    z = np.linspace(0.0, height, n_height + 1)
    wall = np.stack([np.concatenate([outline, np.full((len(outline), 1), zj)], 1) for zj in z])
    v, f = quad_grid(wall, wrap_u=True)  # u ccw, v up → outward
    return [
        (v, f, label0),
        *cap(outline, height, cap_rings, True, label0 + 1),
        *cap(outline, 0.0, cap_rings, False, label0 + 2),
    ]


def tube(n_around: int, outer: float, inner: float, height: float, n_height: int, n_rim: int) -> list[Piece]:
    """A capped pipe about +z from z=0 to ``height``: outer wall (label 0), inner wall (1, facing the
    axis), top rim (2), bottom rim (3); ``n_height`` rows up the walls, ``n_rim`` across the rims."""
    z = np.linspace(0.0, height, n_height + 1)
    unit = ring_points(np.ones(n_around), 0.0)
    lift = lambda r, zz: unit * r + np.array([0.0, 0.0, zz])  # noqa: E731
    v_out, f_out = quad_grid(np.stack([lift(outer, zz) for zz in z]), wrap_u=True)
    v_in, f_in = quad_grid(np.stack([lift(inner, zz) for zz in z]), wrap_u=True)
    r = np.linspace(outer, inner, n_rim + 1)
    v_top, f_top = quad_grid(np.stack([lift(rr, height) for rr in r]), wrap_u=True)  # u ccw, v inward: +z
    v_bot, f_bot = quad_grid(np.stack([lift(rr, 0.0) for rr in r]), wrap_u=True)
    return [
        (v_out, f_out, 0),
        (v_in, flip_winding(f_in), 1),
        (v_top, f_top, 2),
        (v_bot, flip_winding(f_bot), 3),
    ]


def torus_grid(n_major: int, n_minor: int, major: float, minor: float) -> tuple[np.ndarray, np.ndarray]:
    """A torus about +z as one wrapped quad grid, outward: columns follow the major angle (u), rows
    the minor one (v); face k lies in column k % n_major. Returns (vertices (n_minor*n_major, 3),
    faces (n_minor*n_major, 4) int64)."""
    theta = 2 * np.pi * np.arange(n_major) / n_major
    phi = 2 * np.pi * np.arange(n_minor) / n_minor
    th, ph = np.meshgrid(theta, phi)  # rows: minor angle (v), cols: major angle (u)
    rad = major + minor * np.cos(ph)
    pts = np.stack([rad * np.cos(th), rad * np.sin(th), minor * np.sin(ph)], axis=-1)
    return quad_grid(pts, wrap_u=True, wrap_v=True)  # d/du ccw × d/dv (up on the outside) → outward


def axis_coords(half: float, bevel: float, n_bevel: int, n_flat: int) -> np.ndarray:
    """Grid coordinates along one box axis, denser inside the bevel zones at both ends."""
    if bevel <= 0 or n_bevel == 0:
        return np.linspace(-half, half, n_flat + 1)
    lo = np.linspace(-half, -half + bevel, n_bevel + 1)[:-1]
    mid = np.linspace(-half + bevel, half - bevel, n_flat + 1)
    hi = np.linspace(half - bevel, half, n_bevel + 1)[1:]
    return np.concatenate([lo, mid, hi])


def box_sides(coords: Sequence[np.ndarray], halves: np.ndarray, label0: int) -> list[Piece]:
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
            v, f = quad_grid(pts)
            pieces.append((v, f, label0 + 2 * axis + k))
    return pieces


def round_box(verts: np.ndarray, halves: np.ndarray, radius: float) -> np.ndarray:
    """Project box-surface points onto the rounded box with corner/edge radius ``radius``."""
    inner = np.clip(verts, -(halves - radius), halves - radius)
    d = verts - inner
    return inner + radius * d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


def extrude_cells(cells: np.ndarray, cell: float, sub: int, depth: float, n_depth: int) -> list[Piece]:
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
            v, f = quad_grid(np.concatenate([base, np.full(base.shape[:2] + (1,), z)], axis=-1))
            pieces.append((v, flip_winding(f) if flip else f, label))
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
            v, f = quad_grid(pts)
            pieces.append((v, f, label))
    return pieces


def staircase(steps: int, sub: int, depth: float, n_depth: int) -> list[Piece]:
    """A staircase of ``steps`` equal steps: ``depth`` along x in [0, depth], the 1 x 1 profile in
    (y, z) with y in [0, 1], z in [-1, 0], rising with y. The profile is extruded by
    :func:`extrude_cells` (``sub`` subdivisions per cell side, ``n_depth`` rows along the depth)."""
    cells = np.arange(steps)[None, :] >= (steps - 1 - np.arange(steps))[:, None]  # staircase profile
    pieces = extrude_cells(cells, 1.0 / steps, sub, depth, n_depth)
    # Profile drawn in (x, y), extruded along z → stand it up: (x, y, z) → (z, x, y), a rotation.
    return [(v[:, [2, 0, 1]], f, label) for v, f, label in pieces]


# ----------------------------------------------------------------------------- pieces → Mesh
def assemble_pieces(pieces: Sequence[Piece]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def mesh_from_assembled(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray, *, quad: bool) -> Mesh:
    """The :class:`Mesh` of :func:`assemble_pieces`' output: islands are the edge-connected face sets
    of each label (dense ids, numbered by first face); fan-triangulated when ``quad`` is False."""
    island = _islands_as_components(faces, labels)
    if not quad:
        tris, src = triangulate_faces(faces)
        faces = np.concatenate([tris, -np.ones((len(tris), 1), np.int64)], axis=1)
        island = island[src]
    return Mesh(vertices=vertices, faces=faces, face_island=island)


def mesh_from_pieces(pieces: Sequence[Piece], *, quad: bool = True) -> Mesh:
    """A :class:`Mesh` from builder pieces: seams welded, one island per edge-connected label set.

    The parametric families end in this one step; the procedural ones assemble first (to check the
    face budget) and then call :func:`mesh_from_assembled`.
    """
    return mesh_from_assembled(*assemble_pieces(pieces), quad=quad)
