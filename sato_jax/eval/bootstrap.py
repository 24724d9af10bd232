"""Paired bootstrap intervals for the difference of two medians over the same items.

The generalisation benchmark scores the model and a baseline on the same held-out meshes; the
question "is the model's median above the baseline's?" is answered by resampling the meshes (pairs
kept together) and recomputing median(model) − median(baseline) on each resample.
"""

from __future__ import annotations

import numpy as np


def paired_median_difference_ci(
    first, second, *, resamples: int = 2000, level: float = 0.9, seed: int = 0
) -> tuple[float, float]:
    """Percentile interval of median(first[idx]) − median(second[idx]) over ``resamples`` resamples.

    first, second: (N,) float, paired by position (the same N items, drawn with replacement as
    pairs). Returns (low, high) at ``level`` (0.9: the 5th and 95th percentiles). Deterministic for
    ``seed``.
    """
    first, second = np.asarray(first, dtype=np.float64), np.asarray(second, dtype=np.float64)
    if first.ndim != 1 or first.shape != second.shape or len(first) == 0:
        raise ValueError(
            f"need two non-empty (N,) arrays of the same length, got {first.shape} and {second.shape}"
        )
    if not (np.isfinite(first).all() and np.isfinite(second).all()):
        raise ValueError("paired_median_difference_ci: values must be finite (score a failure as 0, not NaN)")
    if resamples < 1 or not 0.0 < level < 1.0:
        raise ValueError(f"need resamples >= 1 and 0 < level < 1, got {resamples}, {level}")
    idx = np.random.default_rng(seed).integers(0, len(first), size=(resamples, len(first)))
    diffs = np.median(first[idx], axis=1) - np.median(second[idx], axis=1)
    tail = (1.0 - level) / 2
    low, high = np.quantile(diffs, [tail, 1.0 - tail])
    return float(low), float(high)
