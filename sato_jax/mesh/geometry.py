"""Surface geometry of a mesh: area-weighted point sampling with normals, the zero-area check, and
the Chamfer distance of two point sets. Training examples, conditioning, best-of-K reranking and
evaluation all sample and compare surfaces through these (NumPy; scipy only inside Chamfer)."""

from __future__ import annotations

import numpy as np

from sato_jax.mesh.triangulate import triangulate_faces


def _triangle_corners_and_cross(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fan triangles of ``faces`` (F, 3) or (F, 4) int: (corners (T, 3, 3) float64, edge cross
    products (T, 3) float64, whose norm is twice the triangle area and direction its normal)."""
    corners = np.asarray(vertices, dtype=np.float64)[triangulate_faces(faces)[0]]
    return corners, np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, num_points: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Sample points uniformly by area on a mesh's surface.

    vertices: (N, 3) float; faces: (F, 3) or (F, 4) int (-1 padded quads are fanned).
    Returns (points (num_points, 3) float64, normals (num_points, 3) float64, unit length;
    the normal of the triangle each point lies on). Zero-area meshes give points at the
    vertices with +z normals rather than NaNs.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    corners, cross = _triangle_corners_and_cross(vertices, faces)
    double_area = np.linalg.norm(cross, axis=1)
    total = double_area.sum()
    if len(corners) == 0 or not np.isfinite(total) or total <= 0:
        idx = rng.integers(0, max(len(vertices), 1), size=num_points)
        pts = vertices[idx] if len(vertices) else np.zeros((num_points, 3))
        normals = np.tile([0.0, 0.0, 1.0], (num_points, 1))
        return pts, normals
    cdf = np.cumsum(double_area)
    # Sorted uniforms from normalized exponential spacings (exact order statistics, O(P)):
    # searchsorted and the per-face gathers then walk memory in order, ~3x faster than random
    # queries. A final random permutation restores i.i.d. order (an encoder may take a prefix).
    spacings = np.cumsum(rng.exponential(size=num_points + 1))
    targets = spacings[:-1] * (cdf[-1] / spacings[-1])
    face_idx = np.minimum(np.searchsorted(cdf, targets, side="right"), len(corners) - 1)
    # Uniform barycentrics by folding the unit square.
    u, v = rng.random(num_points), rng.random(num_points)
    fold = u + v > 1.0
    u[fold], v[fold] = 1.0 - u[fold], 1.0 - v[fold]
    origin = corners[:, 0]
    unit_normals = cross / np.maximum(double_area, 1e-300)[:, None]
    # One (T, 12) table and np.take (much faster than fancy indexing) for all per-face data.
    table = np.concatenate([origin, corners[:, 1] - origin, corners[:, 2] - origin, unit_normals], axis=1)
    per_point = np.take(table, face_idx, axis=0)
    points = per_point[:, 0:3] + u[:, None] * per_point[:, 3:6] + v[:, None] * per_point[:, 6:9]
    order = rng.permutation(num_points)
    return np.take(points, order, axis=0), np.take(per_point[:, 9:12], order, axis=0)


def has_area(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """True when at least one face (F, 3) or (F, 4) int of ``vertices`` (N, 3) has non-zero area."""
    _, cross = _triangle_corners_and_cross(vertices, faces)
    return bool(np.any(np.linalg.norm(cross, axis=1) > 0))


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance of two point sets: (mean_a min_b |a-b| + mean_b min_a |a-b|) / 2.

    a: (N, 3), b: (M, 3) float, both non-empty. Exact (KD-trees, float64).
    """
    from scipy.spatial import cKDTree

    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != 3 or b.shape[1] != 3 or not len(a) or not len(b):
        raise ValueError(f"chamfer_distance needs two non-empty (N, 3) arrays, got {a.shape} and {b.shape}")
    a_to_b = cKDTree(b).query(a, k=1)[0].mean()
    b_to_a = cKDTree(a).query(b, k=1)[0].mean()
    return float((a_to_b + b_to_a) / 2)
