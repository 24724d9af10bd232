"""The benchmarks' one JSON-line writer: strict JSON, where a non-finite number becomes null.

``emit(record)`` prints ``record`` as one line of strict JSON (``allow_nan=False``) and flushes.
Every float that is NaN or ±inf (Python or NumPy, at any depth of nested dicts, lists and tuples)
is written as ``null``, and the record gains ``"non_finite": [...]``, the dotted paths of what was
replaced (``"angle_distortion"``, ``"time_split_ms.encode_ms_max"``, ``"peak_readings.2"`` for
list item 2); the field is absent when nothing was. NumPy scalars and arrays become Python
numbers, booleans and lists.
"""

from __future__ import annotations

import json
import math

import numpy as np


def strict(record: dict) -> dict:
    """A copy of ``record`` fit for ``json.dumps(..., allow_nan=False)``; see the module docstring."""
    replaced: list[str] = []
    out = _clean(record, "", replaced)
    if replaced:
        out["non_finite"] = [*out.get("non_finite", []), *replaced]
    return out


def emit(record: dict | None = None, /, **fields) -> None:
    """Print ``{**record, **fields}`` as one strict-JSON line (non-finite floats as null), flushed."""
    print(json.dumps(strict({**(record or {}), **fields}), allow_nan=False), flush=True)


def _clean(value, path: str, replaced: list[str]):
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        if math.isfinite(value):
            return value
        replaced.append(path)
        return None
    if isinstance(value, dict):
        items = ((k.item() if isinstance(k, np.generic) else k, v) for k, v in value.items())
        return {k: _clean(v, f"{path}.{k}" if path else str(k), replaced) for k, v in items}
    if isinstance(value, (list, tuple)):
        return [_clean(v, f"{path}.{i}" if path else str(i), replaced) for i, v in enumerate(value)]
    return value
