"""Scoring of the generalisation benchmark: metrics of (prediction, ground truth) pairs in worker
processes, vertex error in grid cells, the triangle-count match, and the medians / fractions its
rows report."""

from __future__ import annotations

import contextlib
import multiprocessing

import numpy as np

EMPTY_SCORE = {"f1": 0.0, "cd": None, "nc": None, "hd": None, "error": "no face decoded"}


@contextlib.contextmanager
def worker_pool(workers: int):
    """A ``run(fn, jobs) -> list`` over ``workers`` spawned processes (in this process for 1), opened
    once for every stage (a spawned process takes seconds to import the package)."""
    if workers <= 1:
        yield lambda fn, jobs: list(map(fn, jobs))
        return
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        yield lambda fn, jobs: pool.map(fn, jobs, chunksize=1)


def _score(job):
    """(key, metrics dict or error) of one pred/gt pair; runs in a worker process."""
    from sato_jax.eval.metrics import mesh_metrics

    key, pred, gt, (num_points, f1_points), seed = job
    try:
        g = mesh_metrics(pred, gt, num_points=num_points, seed=seed, f1_points=f1_points)
        return key, {"f1": round(g.f1, 4), "cd": round(g.cd, 6), "nc": round(g.nc, 4), "hd": round(g.hd, 5)}
    except ValueError as err:  # an empty / degenerate prediction scores as a failure
        return key, {"f1": 0.0, "cd": None, "nc": None, "hd": None, "error": str(err)}


def score_pairs(pairs: dict, sample_counts: tuple[int, int], seed: int, run) -> dict:
    """{key: (pred Mesh | None, gt Mesh)} → {key: metrics}; a missing prediction scores F1 0."""
    jobs = [(key, pred, gt, sample_counts, seed) for key, (pred, gt) in pairs.items() if pred is not None]
    scores = dict(run(_score, jobs))
    return {key: scores.get(key, EMPTY_SCORE) for key in pairs}


def vertex_error_cells(pred, gt) -> float | None:
    """Median distance from each vertex of ``pred`` to the nearest vertex of ``gt``, in grid cells
    (1 / 512 of the normalized extent): how precisely the model places vertices. F1's τ = 0.003 is
    1.5 cells, so a median well above that is what F1 cannot forgive. None: no prediction."""
    from scipy.spatial import cKDTree

    from sato_jax.tokenizer.vocab import GRID

    if pred is None:
        return None
    distances = cKDTree(np.asarray(gt.vertices, np.float64)).query(np.asarray(pred.vertices, np.float64))[0]
    return round(float(np.median(distances) * GRID), 3)


def same_triangle_count(pred, gt) -> bool:
    """Whether ``pred`` has as many triangles as the ground truth, a quad counting two (a quad
    mesh's faces can pair its triangles differently and still be the same surface). False: nothing
    decoded."""
    return pred is not None and len(pred.triangles()) == len(gt.triangles())


def median_or_none(values) -> float | None:
    finite = [v for v in values if v is not None and np.isfinite(v)]
    return round(float(np.median(finite)), 6) if finite else None


def by_family(items, values, reduce=None) -> dict:
    """{family: ``reduce`` (default: the median) of ``values``} over ``items`` (dicts with a
    ``family``), families in order of first appearance."""
    reduce = reduce or median_or_none
    families = dict.fromkeys(item["family"] for item in items)
    return {
        family: reduce([v for item, v in zip(items, values) if item["family"] == family])
        for family in families
    }


def fraction(flags) -> float:
    return round(float(np.mean(flags)), 4)


def decoded_fraction_of(meshes) -> float:
    return round(float(np.mean([m is not None for m in meshes])), 4)
