"""Geometry metrics between two meshes (paper Sec. 5.1, SPEC §7): NC, CD, HD, F1.

Protocol: both meshes are normalized independently as in SPEC §2.1 (bounding-box centre of the
referenced vertices to the origin, longest side 1), `num_points` points with normals are sampled
area-uniformly on each surface, and nearest neighbours are found with a KD-tree
(`scipy.spatial.cKDTree`, single worker). With d_pg(i) = min_j |p_i - g_j| (pred → gt) and
d_gp(j) = min_i |g_j - p_i| (gt → pred), Euclidean, not squared:

    CD = (mean_i d_pg(i) + mean_j d_gp(j)) / 2
    HD = max(max_i d_pg(i), max_j d_gp(j))
    precision = mean_i [d_pg(i) < tau],  recall = mean_j [d_gp(j) < tau],  tau = 0.003
    F1 = 2 P R / (P + R)   (0 when P + R = 0)
    NC = (mean_i |n_p(i) . n_g(nn_pg(i))| + mean_j |n_g(j) . n_p(nn_gp(j))|) / 2

NC uses the absolute dot product because generated meshes carry no reliable winding (SPEC §2.5).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from sato_jax.mesh import Mesh, has_area, normalize_vertices, sample_surface

DEFAULT_NUM_POINTS = 100_000
DEFAULT_F1_THRESHOLD = 0.003


@dataclasses.dataclass(frozen=True)
class GeometryMetrics:
    """Scalar metrics of one pred/gt pair (see the module docstring for the formulas)."""

    nc: float
    cd: float
    hd: float
    f1: float
    precision: float
    recall: float

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


def normalize_to_unit_box(vertices: np.ndarray) -> np.ndarray:
    """SPEC §2.1 normalization (`normalize_vertices`: bbox centre to the origin, longest side 1).

    vertices: (N, 3) float. Returns (N, 3) float64. Raises ValueError for an empty vertex set,
    non-finite coordinates or a zero-extent bounding box (all vertices at one point), which has
    no scale to normalize and would otherwise compare as a point.
    """
    vertices = normalize_vertices(vertices)
    if float(np.ptp(vertices, axis=0).max()) <= 0.0:
        raise ValueError("mesh has a zero-extent bounding box (all vertices coincide)")
    return vertices


def referenced_submesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop vertices no face uses (they would distort the bounding box).

    vertices: (N, 3) float; faces: (F, 3|4) int, -1 padded. Returns (vertices (M, 3) float64,
    faces (F, 3|4) int64 re-indexed, -1 kept). Raises ValueError when a face index is out of range.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    used_mask = faces >= 0
    if faces.ndim != 2 or faces.shape[1] not in (3, 4) or np.any(faces[:, :3] < 0):
        raise ValueError(f"faces must be (F, 3|4) with only a 4th corner -1, got shape {faces.shape}")
    if np.any(faces[used_mask] >= len(vertices)):
        raise ValueError(f"face index {int(faces.max())} out of range for {len(vertices)} vertices")
    used = np.unique(faces[used_mask])
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    new_faces = np.where(used_mask, remap[np.where(used_mask, faces, 0)], -1)
    return vertices[used], new_faces


def normalized_surface_samples(
    mesh: Mesh, num_points: int, rng: np.random.Generator, normalize: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Normalize `mesh` (SPEC §2.1; skipped when `normalize` is False) and sample it area-uniformly.

    Returns (points (num_points, 3) float64, unit normals (num_points, 3) float64).
    Raises ValueError naming the problem for meshes without faces or without surface area.
    """
    if mesh.faces is None or len(mesh.faces) == 0:
        raise ValueError("mesh has no faces")
    vertices, faces = referenced_submesh(mesh.vertices, mesh.faces)
    vertices = normalize_to_unit_box(vertices) if normalize else vertices
    if not has_area(vertices, faces):
        raise ValueError("mesh has zero surface area (every face is degenerate)")
    return sample_surface(vertices, faces, num_points, rng)


def point_cloud_metrics(
    pred_points: np.ndarray,
    pred_normals: np.ndarray,
    gt_points: np.ndarray,
    gt_normals: np.ndarray,
    threshold: float = DEFAULT_F1_THRESHOLD,
) -> GeometryMetrics:
    """NC, CD, HD, F1 between two oriented point sets (formulas in the module docstring).

    pred_points/pred_normals: (P, 3) float; gt_points/gt_normals: (G, 3) float; normals unit length.
    """
    pred_points = np.asarray(pred_points, dtype=np.float64)
    gt_points = np.asarray(gt_points, dtype=np.float64)
    for name, arr in (("pred_points", pred_points), ("gt_points", gt_points)):
        if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
            raise ValueError(f"{name} must be a non-empty (N, 3) array, got shape {arr.shape}")
    # balanced_tree/compact_nodes off: ~2x faster builds, queries barely slower for 3-D samples.
    gt_tree = cKDTree(gt_points, balanced_tree=False, compact_nodes=False)
    pred_tree = cKDTree(pred_points, balanced_tree=False, compact_nodes=False)
    d_pg, nn_pg = gt_tree.query(pred_points, k=1, workers=1)
    d_gp, nn_gp = pred_tree.query(gt_points, k=1, workers=1)
    nc_pg = np.abs(np.einsum("ij,ij->i", pred_normals, gt_normals[nn_pg])).mean()
    nc_gp = np.abs(np.einsum("ij,ij->i", gt_normals, pred_normals[nn_gp])).mean()
    precision = float(np.mean(d_pg < threshold))
    recall = float(np.mean(d_gp < threshold))
    f1 = 0.0 if precision + recall == 0.0 else 2.0 * precision * recall / (precision + recall)
    return GeometryMetrics(
        nc=float((nc_pg + nc_gp) / 2.0),
        cd=float((d_pg.mean() + d_gp.mean()) / 2.0),
        hd=float(max(d_pg.max(), d_gp.max())),
        f1=float(f1),
        precision=precision,
        recall=recall,
    )


def f1_from_points(pred_points: np.ndarray, gt_points: np.ndarray, threshold: float = DEFAULT_F1_THRESHOLD):
    """(f1, precision, recall) of two (N, 3) point sets: the F1 of `point_cloud_metrics`, exactly.

    Only "nearer than tau?" matters, so the KD-tree searches are bounded by tau: fast for dense
    samples of surfaces far apart, where an unbounded nearest-neighbour search visits every sample
    within the (large) true distance (600K samples: ~0.5 s instead of ~30 s for a poor prediction).
    """
    gt_tree = cKDTree(gt_points, balanced_tree=False, compact_nodes=False)
    pred_tree = cKDTree(pred_points, balanced_tree=False, compact_nodes=False)
    precision = float(np.mean(gt_tree.query(pred_points, k=1, distance_upper_bound=threshold)[0] < threshold))
    recall = float(np.mean(pred_tree.query(gt_points, k=1, distance_upper_bound=threshold)[0] < threshold))
    f1 = 0.0 if precision + recall == 0.0 else 2.0 * precision * recall / (precision + recall)
    return f1, precision, recall


def _paired_samples(pred: Mesh, gt: Mesh, num_points: int, seed, same_samples: bool, normalize: bool):
    """((pred points, normals), (gt points, normals)) drawn as `mesh_metrics` documents."""
    if num_points < 1:
        raise ValueError(f"num_points must be >= 1, got {num_points}")
    if same_samples:
        streams = [np.random.SeedSequence(seed), np.random.SeedSequence(seed)]
    else:
        streams = np.random.SeedSequence(seed).spawn(2)
    samples = []
    for name, mesh, stream in (("pred", pred, streams[0]), ("gt", gt, streams[1])):
        try:
            samples.append(
                normalized_surface_samples(mesh, num_points, np.random.default_rng(stream), normalize)
            )
        except ValueError as err:
            raise ValueError(f"{name}: {err}") from err
    return samples


def mesh_metrics(
    pred: Mesh,
    gt: Mesh,
    num_points: int = DEFAULT_NUM_POINTS,
    seed: int = 0,
    threshold: float = DEFAULT_F1_THRESHOLD,
    same_samples: bool = False,
    normalize: bool = True,
    f1_points: int | None = None,
) -> GeometryMetrics:
    """The paper's geometry metrics of `pred` against `gt` (module docstring).

    Seeded: the pred and gt samples come from two independent streams spawned from `seed`
    (the paper's protocol). `same_samples=True` draws both from one stream restarted at `seed`,
    so a mesh against itself gives CD = HD = 0, F1 = NC = 1 exactly; with independent streams it
    gives the sampling floor instead. `normalize=False` compares the meshes in their own coordinates
    (for analytic checks; the paper's protocol normalizes). `f1_points`: F1 / precision / recall
    from their own, denser samples (seed + 1; `f1_from_points`), CD / HD / NC from `num_points`
    ones: F1 at 0.003 needs ~1M samples on a unit shape to reach its floor, CD does not.
    Raises ValueError naming "pred" or "gt" for unusable meshes.
    """
    (pred_points, pred_normals), (gt_points, gt_normals) = _paired_samples(
        pred, gt, num_points, seed, same_samples, normalize
    )
    metrics = point_cloud_metrics(pred_points, pred_normals, gt_points, gt_normals, threshold)
    if f1_points is None:
        return metrics
    (pred_dense, _), (gt_dense, _) = _paired_samples(pred, gt, f1_points, seed + 1, same_samples, normalize)
    f1, precision, recall = f1_from_points(pred_dense, gt_dense, threshold)
    return dataclasses.replace(metrics, f1=f1, precision=precision, recall=recall)
