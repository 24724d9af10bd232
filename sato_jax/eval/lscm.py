"""Least-squares conformal maps (Lévy et al. 2002; Blender's "Conformal" unwrap) for one chart, and
a shelf packer that lays charts out side by side in [0, 1]^2.

LSCM minimizes sum_T A_T |R grad(u) - grad(v)|^2 over a connected triangle chart (R = rotation by
+90 degrees; zero exactly for a similarity map), with two vertices pinned to fix the similarity.
Solved by libigl (`igl.lscm`, a standard, well-kept implementation): deterministic, direct solve.
"""

from __future__ import annotations

import igl
import numpy as np

from sato_jax.mesh import face_components


def _pins(vertices: np.ndarray) -> tuple[int, int]:
    """Two far-apart vertices: the extremes along the chart's longest bounding-box axis."""
    axis = int(np.argmax(np.ptp(vertices, axis=0)))
    return int(np.argmin(vertices[:, axis])), int(np.argmax(vertices[:, axis]))


def _lscm_connected(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """igl.lscm on one connected, fully referenced, non-degenerate chart → (N, 2) UVs."""
    pin_a, pin_b = _pins(vertices)
    if pin_a == pin_b:
        return np.zeros((len(vertices), 2))
    pinned_val = np.array([[0.0, 0.0], [np.linalg.norm(vertices[pin_b] - vertices[pin_a]), 0.0]])
    uv, _ = igl.lscm(vertices, triangles, np.array([pin_a, pin_b], dtype=np.int64), pinned_val)
    uv = np.asarray(uv, dtype=np.float64)
    if uv.shape != (len(vertices), 2) or not np.all(np.isfinite(uv)):
        raise ValueError(f"LSCM system of a {len(triangles)}-triangle chart is singular")
    return uv


def lscm_chart(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Conformally flatten one chart with libigl's LSCM.

    vertices: (N, 3) float; triangles: (T, 3) int, consistently wound. Degenerate triangles
    are dropped first. libigl needs a connected system with every vertex referenced (else
    it is singular), so each connected piece of the remaining triangles is solved on its
    own, pinned at two far-apart vertices at their 3-D distance (results at 3-D scale), and
    pieces are laid side by side along u. Vertices touching only degenerate triangles get
    UV (0, 0). Returns (N, 2) float64 UVs.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    n = len(vertices)
    uv = np.zeros((n, 2))
    if n < 3 or len(triangles) == 0:
        return uv
    corners = vertices[triangles]
    double_area = np.linalg.norm(
        np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1
    )
    triangles = triangles[double_area > 1e-14 * max(double_area.max(initial=0.0), 1e-300)]
    if len(triangles) == 0:
        return uv
    triangle_piece = face_components(triangles, "vertex")
    # Pieces are laid out in the order of their lowest vertex id (pieces share no vertex).
    lowest = np.full(int(triangle_piece.max()) + 1, n)
    np.minimum.at(lowest, triangle_piece, triangles.min(axis=1))
    u_offset = 0.0
    for piece in np.argsort(lowest):
        piece_tris = triangles[triangle_piece == piece]
        used, local = np.unique(piece_tris, return_inverse=True)
        piece_uv = _lscm_connected(
            np.ascontiguousarray(vertices[used]), np.ascontiguousarray(local.reshape(-1, 3))
        )
        piece_uv = piece_uv - piece_uv.min(axis=0) + np.array([u_offset, 0.0])
        u_offset = float(piece_uv[:, 0].max()) * 1.05 + 1e-9
        uv[used] = piece_uv
    return uv


def shelf_pack(chart_uvs: list[np.ndarray], padding: float = 0.01) -> list[np.ndarray]:
    """Translate charts (each (N_i, 2) float, mutually to scale) into non-overlapping bounding
    boxes on shelves, then scale everything uniformly into [0, 1]^2. Returns new (N_i, 2) arrays."""
    if not chart_uvs:
        return []
    lows = [uv.min(axis=0) if len(uv) else np.zeros(2) for uv in chart_uvs]
    sizes = np.array([(uv.max(axis=0) - lo) if len(uv) else np.zeros(2) for uv, lo in zip(chart_uvs, lows)])
    pad = padding * max(float(np.sqrt(np.sum(sizes[:, 0] * sizes[:, 1]))), 1e-12)
    width = max(float(np.sqrt(np.sum((sizes[:, 0] + pad) * (sizes[:, 1] + pad)))), float(sizes[:, 0].max()))
    order = np.argsort(-sizes[:, 1], kind="stable")
    offsets = np.zeros((len(chart_uvs), 2))
    x = y = shelf_height = 0.0
    for k in order:
        if x > 0 and x + sizes[k, 0] > width:
            x, y, shelf_height = 0.0, y + shelf_height + pad, 0.0
        offsets[k] = (x, y)
        x += sizes[k, 0] + pad
        shelf_height = max(shelf_height, sizes[k, 1])
    placed = [uv - lo + off for uv, lo, off in zip(chart_uvs, lows, offsets)]
    extent = max(float(max(p.max() for p in placed if len(p))), 1e-300)
    return [p / extent for p in placed]
