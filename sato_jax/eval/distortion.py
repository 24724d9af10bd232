"""UV distortion metrics (paper Sec. 5.2, Table 7) from per-triangle Jacobian singular values.

For a triangle with 3-D corners p0, p1, p2 and UV corners u0, u1, u2, the Jacobian J (2x2) maps
the triangle's own orthonormal 2-D frame onto UV space; its singular values s1 >= s2 >= 0 give

    L2 stretch          sqrt((s1^2 + s2^2) / 2)           ideal 1
    area distortion     |log(s1 s2)|                      ideal 0
    angle distortion    s1 / s2                           ideal 1
    symmetric Dirichlet s1^2 + s2^2 + 1/s1^2 + 1/s2^2     ideal 4

Before the Jacobians are taken, each island's UVs are scaled uniformly so its total UV area equals
its total 3-D area (per-island normalization: a chart's texel density is not a distortion). Each
metric is summarized by its 3-D-area-weighted median over all non-degenerate triangles.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sato_jax.mesh import face_components
from sato_jax.mesh.obj import read_obj_uv

METRIC_NAMES = ("l2_stretch", "area_distortion", "angle_distortion", "sym_dirichlet")


@dataclasses.dataclass(frozen=True)
class UVDistortion:
    """Area-weighted medians of the four metrics plus counts of what was left out or odd.

    degenerate_3d: triangles with (near) zero 3-D area, excluded from the medians.
    degenerate_uv: triangles with zero UV area (s2 = 0: infinite angle/area/Dirichlet values,
      kept in the medians; they only move a median when they hold half the area).
    flipped: triangles whose UV orientation is opposite to the dominant (by area) orientation of
      their UV chart (triangles connected through shared UV vertices); a mirrored chart is not a flip.
    """

    l2_stretch: float
    area_distortion: float
    angle_distortion: float
    sym_dirichlet: float
    triangles: int
    degenerate_3d: int
    degenerate_uv: int
    flipped: int

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def triangle_areas_3d(corners: np.ndarray) -> np.ndarray:
    """corners: (T, 3, 3) float → (T,) float64 triangle areas."""
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    return 0.5 * np.linalg.norm(cross, axis=1)


def signed_uv_areas(uv_corners: np.ndarray) -> np.ndarray:
    """uv_corners: (T, 3, 2) float → (T,) float64 signed areas (positive = counter-clockwise)."""
    e1 = uv_corners[:, 1] - uv_corners[:, 0]
    e2 = uv_corners[:, 2] - uv_corners[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def jacobians(corners: np.ndarray, uv_corners: np.ndarray) -> np.ndarray:
    """Per-triangle Jacobian of the 3-D → UV map.

    corners: (T, 3, 3) float, non-degenerate triangles; uv_corners: (T, 3, 2) float.
    Returns (T, 2, 2) float64 J with J @ [q1 q2] = [u1-u0 u2-u0], where q1, q2 are the edge
    vectors p1-p0, p2-p0 in the orthonormal frame x = (p1-p0)/|p1-p0|, y = n x x.
    """
    corners = np.asarray(corners, dtype=np.float64)
    uv_corners = np.asarray(uv_corners, dtype=np.float64)
    e1 = corners[:, 1] - corners[:, 0]
    e2 = corners[:, 2] - corners[:, 0]
    len1 = np.linalg.norm(e1, axis=1)
    x_axis = e1 / len1[:, None]
    normal = np.cross(e1, e2)
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    y_axis = np.cross(normal, x_axis)
    # Q = [[|e1|, e2.x], [0, e2.y]] (columns are the local edge vectors); Q^-1 in closed form.
    a, b, d = len1, np.einsum("ij,ij->i", e2, x_axis), np.einsum("ij,ij->i", e2, y_axis)
    q_inv = np.zeros((len(corners), 2, 2))
    q_inv[:, 0, 0] = 1.0 / a
    q_inv[:, 0, 1] = -b / (a * d)
    q_inv[:, 1, 1] = 1.0 / d
    uv_edges = np.stack([uv_corners[:, 1] - uv_corners[:, 0], uv_corners[:, 2] - uv_corners[:, 0]], axis=2)
    return uv_edges @ q_inv


def singular_values_2x2(jac: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """jac: (T, 2, 2) float → (s1, s2), each (T,) float64, s1 >= s2 >= 0 (closed form)."""
    jac = np.asarray(jac, dtype=np.float64)
    frob = np.sum(jac**2, axis=(1, 2))
    det = jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]
    # s1^2 + s2^2 = |J|_F^2 and s1 s2 = |det J|; the square root below is of (s1^2 - s2^2)^2.
    disc = np.sqrt(np.maximum(frob**2 - 4.0 * det**2, 0.0))
    s1 = np.sqrt(np.maximum((frob + disc) / 2.0, 0.0))
    s2 = np.abs(det) / np.where(s1 > 0, s1, 1.0)
    return s1, s2


def distortion_per_triangle(s1: np.ndarray, s2: np.ndarray) -> dict[str, np.ndarray]:
    """The four metrics per triangle from singular values (T,) each; s2 = 0 gives inf, not NaN."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv1 = np.where(s1 > 0, 1.0 / np.where(s1 > 0, s1, 1.0) ** 2, np.inf)
        inv2 = np.where(s2 > 0, 1.0 / np.where(s2 > 0, s2, 1.0) ** 2, np.inf)
        prod = s1 * s2
        return {
            "l2_stretch": np.sqrt((s1**2 + s2**2) / 2.0),
            "area_distortion": np.where(prod > 0, np.abs(np.log(np.where(prod > 0, prod, 1.0))), np.inf),
            "angle_distortion": np.where(s2 > 0, s1 / np.where(s2 > 0, s2, 1.0), np.inf),
            "sym_dirichlet": s1**2 + s2**2 + inv1 + inv2,
        }


def weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """Lower weighted median: the smallest value whose cumulative weight reaches half the total.

    values, weights: (T,) float, weights >= 0 with a positive sum. NaN values are not allowed.
    """
    values = np.asarray(values, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    if len(values) == 0 or not weights.sum() > 0:
        raise ValueError("weighted_median needs at least one value with positive weight")
    order = np.argsort(values, kind="stable")
    cumulative = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cumulative, 0.5 * cumulative[-1], side="left")])


def normalize_island_uv_scale(
    uv_corners: np.ndarray, areas_3d: np.ndarray, triangle_island: np.ndarray
) -> np.ndarray:
    """Scale each island's UVs so its total UV area equals its total 3-D area.

    uv_corners: (T, 3, 2) float; areas_3d: (T,) float; triangle_island: (T,) int island ids.
    Returns (T, 3, 2) float64. An island with zero UV area is left unscaled (its triangles then
    count as degenerate_uv).
    """
    uv_corners = np.asarray(uv_corners, dtype=np.float64)
    _, inverse = np.unique(triangle_island, return_inverse=True)
    uv_area = np.bincount(inverse, weights=np.abs(signed_uv_areas(uv_corners)))
    area_3d = np.bincount(inverse, weights=areas_3d)
    scale = np.where(uv_area > 0, np.sqrt(area_3d / np.where(uv_area > 0, uv_area, 1.0)), 1.0)
    return uv_corners * scale[inverse][:, None, None]


def uv_distortion(
    vertices: np.ndarray,
    triangles: np.ndarray,
    uvs: np.ndarray,
    uv_triangles: np.ndarray,
    triangle_island: np.ndarray | None = None,
) -> UVDistortion:
    """Area-weighted median distortion of a UV map (module docstring).

    vertices: (N, 3) float positions; triangles: (T, 3) int into vertices; uvs: (M, 2) float;
    uv_triangles: (T, 3) int into uvs (per-corner texture indices, so seams may split UVs);
    triangle_island: (T,) int island id per triangle, or None for one island.
    Raises ValueError when shapes disagree, an index is out of range, a position or texture
    coordinate is NaN / inf (naming how many), or no triangle has positive 3-D area.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    uvs = np.asarray(uvs, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    uv_triangles = np.asarray(uv_triangles, dtype=np.int64)
    if triangles.shape != uv_triangles.shape or triangles.ndim != 2 or triangles.shape[1] != 3:
        raise ValueError(
            f"triangles {triangles.shape} and uv_triangles {uv_triangles.shape} must both be (T, 3)"
        )
    if triangle_island is None:
        triangle_island = np.zeros(len(triangles), dtype=np.int64)
    triangle_island = np.asarray(triangle_island)
    if triangle_island.shape != (len(triangles),):
        raise ValueError(f"triangle_island must have shape ({len(triangles)},), got {triangle_island.shape}")
    for name, index, table in (("triangles", triangles, vertices), ("uv_triangles", uv_triangles, uvs)):
        if index.size and (index.min() < 0 or index.max() >= len(table)):
            raise ValueError(
                f"{name} index out of range: values in [{index.min()}, {index.max()}] for {len(table)} entries"
            )
    # Non-finite inputs would pass silently: a NaN UV makes its island's area NaN (then left
    # unscaled) and sorts last in the weighted median, so half a surface could score as ideal.
    for name, values, index in (
        ("vertex positions", vertices, triangles),
        ("texture coordinates", uvs, uv_triangles),
    ):
        bad = ~np.isfinite(values).all(axis=-1)
        if np.any(bad[index]):
            raise ValueError(
                f"{name}: {int(np.sum(bad))} of {len(values)} are NaN or inf "
                f"({int(np.sum(bad[index].any(axis=1)))} of {len(index)} triangles use one)"
            )
    corners = vertices[triangles]
    uv_corners = uvs[uv_triangles]
    areas = triangle_areas_3d(corners)
    # Relative threshold: slivers below 1e-12 of the mean area have no meaningful Jacobian.
    valid = areas > 1e-12 * max(float(areas.mean()) if len(areas) else 0.0, 1e-300)
    if not np.any(valid):
        raise ValueError("no triangle with positive 3-D area")
    corners, uv_corners, areas = corners[valid], uv_corners[valid], areas[valid]
    islands = triangle_island[valid]
    uv_corners = normalize_island_uv_scale(uv_corners, areas, islands)
    signed = signed_uv_areas(uv_corners)
    # The flip reference is each UV chart's dominant orientation, by area.
    chart = face_components(uv_triangles[valid], "vertex")  # UV charts: triangles sharing a UV vertex
    orientation = np.sign(np.bincount(chart, weights=signed))[chart]
    flipped = int(np.sum(signed * np.where(orientation == 0, 1.0, orientation) < 0))
    s1, s2 = singular_values_2x2(jacobians(corners, uv_corners))
    per_triangle = distortion_per_triangle(s1, s2)
    medians = {name: weighted_median(per_triangle[name], areas) for name in METRIC_NAMES}
    return UVDistortion(
        **medians,
        triangles=int(len(triangles)),
        degenerate_3d=int(np.sum(~valid)),
        degenerate_uv=int(np.sum(s2 <= 0)),
        flipped=flipped,
    )


def artist_uv_distortion(path) -> UVDistortion:
    """Table 7 distortion of an OBJ's own UV layout (`sato_jax.mesh.obj.read_obj_uv`: per-island
    normalization over its vt-index islands, area-weighted medians) — the paper's "Ground Truth" row."""
    return uv_distortion(*read_obj_uv(path))
