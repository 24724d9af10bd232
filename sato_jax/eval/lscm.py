"""Least-squares conformal maps (Lévy et al. 2002; Blender's "Conformal" unwrap) for one chart, and
a shelf packer that lays charts out side by side in [0, 1]^2.

LSCM minimizes sum_T A_T |R grad(u) - grad(v)|^2 over a connected triangle chart (R = rotation by
+90 degrees; zero exactly for a similarity map), with two vertices pinned to fix the similarity.
Solved as sparse normal equations with SciPy's direct solver: deterministic, no iteration count.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.linalg


def _pins(vertices: np.ndarray) -> tuple[int, int]:
    """Two far-apart vertices: the extremes along the chart's longest bounding-box axis."""
    axis = int(np.argmax(np.ptp(vertices, axis=0)))
    return int(np.argmin(vertices[:, axis])), int(np.argmax(vertices[:, axis]))


def lscm_chart(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Conformally flatten one edge- or vertex-connected chart.

    vertices: (N, 3) float, all referenced; triangles: (T, 3) int, consistently wound, with
    positive areas (degenerate ones get zero weight). Returns (N, 2) float64 UVs at 3-D scale.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    n = len(vertices)
    corners = vertices[triangles]
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    double_area = np.linalg.norm(normal, axis=1)
    ok = double_area > 1e-14 * max(double_area.max(initial=0.0), 1e-300)
    triangles, corners, normal, double_area = triangles[ok], corners[ok], normal[ok], double_area[ok]
    if len(triangles) == 0 or n < 3:
        return np.zeros((n, 2))
    normal /= double_area[:, None]
    # Edge opposite corner j (counter-clockwise), expressed in the triangle's own 2-D frame.
    x_axis = corners[:, 1] - corners[:, 0]
    x_axis /= np.linalg.norm(x_axis, axis=1)[:, None]
    y_axis = np.cross(normal, x_axis)
    opposite = np.stack([corners[:, (j + 2) % 3] - corners[:, (j + 1) % 3] for j in range(3)], axis=1)
    edge_2d = np.stack(
        [np.einsum("tjk,tk->tj", opposite, x_axis), np.einsum("tjk,tk->tj", opposite, y_axis)], axis=2
    )
    # grad f = sum_j f_j R e_j / (2A); R grad u = -sum_j u_j e_j / (2A). Rows weighted by sqrt(A).
    weight = np.sqrt(double_area / 2.0) / double_area  # sqrt(A) / (2A)
    coef_u = -edge_2d * weight[:, None, None]  # (T, 3, 2): [triangle, corner, component]
    rot_e = np.stack([-edge_2d[..., 1], edge_2d[..., 0]], axis=2)
    coef_v = -rot_e * weight[:, None, None]
    t = len(triangles)
    rows = np.repeat((np.arange(t)[:, None] * 2 + np.arange(2)[None, :])[:, None, :], 3, axis=1)  # (T,3,2)
    cols = np.repeat(triangles[:, :, None], 2, axis=2)
    matrix = scipy.sparse.coo_matrix(
        (
            np.concatenate([coef_u.ravel(), coef_v.ravel()]),
            (np.concatenate([rows.ravel(), rows.ravel()]), np.concatenate([cols.ravel(), cols.ravel() + n])),
        ),
        shape=(2 * t, 2 * n),
    ).tocsc()
    pin_a, pin_b = _pins(vertices)
    if pin_a == pin_b:
        return np.zeros((n, 2))
    pinned_idx = np.array([pin_a, pin_b, pin_a + n, pin_b + n])
    pinned_val = np.array([0.0, np.linalg.norm(vertices[pin_b] - vertices[pin_a]), 0.0, 0.0])
    free = np.setdiff1d(np.arange(2 * n), pinned_idx)
    a_free = matrix[:, free]
    rhs = -(matrix[:, pinned_idx] @ pinned_val)
    normal_matrix = (a_free.T @ a_free).tocsc()
    # A tiny ridge keeps vertices that touch only degenerate triangles from making it singular.
    normal_matrix = (
        normal_matrix
        + scipy.sparse.identity(len(free), format="csc") * 1e-12 * normal_matrix.diagonal().mean()
    )
    solution = scipy.sparse.linalg.spsolve(normal_matrix, a_free.T @ rhs)
    if not np.all(np.isfinite(solution)):
        raise ValueError(f"LSCM system of a {len(triangles)}-triangle chart is singular")
    x = np.empty(2 * n)
    x[pinned_idx] = pinned_val
    x[free] = solution
    return np.stack([x[:n], x[n:]], axis=1)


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
