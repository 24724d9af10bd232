"""The SPEC §2.1 frame: bounding-box centre at the origin, longest side 1."""

from __future__ import annotations

import numpy as np


def _check_vertices(vertices) -> np.ndarray:
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (N, 3), got {v.shape}")
    if v.shape[0] == 0:
        raise ValueError("vertices is empty: nothing to normalize")
    if not np.isfinite(v).all():
        bad = int(np.flatnonzero(~np.isfinite(v).all(axis=1))[0])
        raise ValueError(f"vertices contain NaN/inf (first at row {bad})")
    return v


def normalize_vertices(vertices) -> np.ndarray:
    """(N, 3) float → (N, 3) float64: bounding-box centre at the origin, longest side 1.

    All given vertices define the box. A box of zero extent (one point) is left unscaled, so
    every vertex maps to the origin. Raises ValueError on empty or non-finite input.
    """
    v = _check_vertices(vertices)
    lo, hi = v.min(axis=0), v.max(axis=0)
    with np.errstate(over="ignore"):
        extent = float(np.max(hi - lo))
    if not np.isfinite(extent):  # coordinates near float64's limit: the box's side overflows
        raise ValueError(f"vertex coordinates too large: the bounding box spans {lo} to {hi}")
    if extent <= 0.0:
        extent = 1.0
    return (v - (lo / 2 + hi / 2)) / extent  # halves first: lo + hi could overflow
