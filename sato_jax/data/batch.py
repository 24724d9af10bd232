"""The training batch contract: every key of a batch with its shape, dtype and padding value.

``batch_spec(batch_size, window, num_points, pack=..., pack_slots=...)`` is the one description of
what the pipeline yields and the train step consumes; the batch iterators allocate from it, the
trainer picks the device keys from it, and the compile plan builds its abstract batch from it.

Unpacked batch (B rows of W tokens, P points)::

    inputs, targets  int32   [B, W]        PAD where the sequence has ended
    loss_mask        bool    [B, W]        targets != PAD
    points           float32 [B, P, 6]     xyz + unit normal; zeros in a padding row
    example_id       int32   [B]           source index; -1 = padding row       (host only)

Packed batch (``data.pack``, S = ``pack_slots`` examples at most per row) adds ``segment_ids``
int32 [B, W] (0 = row padding, s + 1 = slot s) and has one cloud and one id per slot: ``points``
float32 [B, S, P, 6], ``example_id`` int32 [B, S] (−1 = empty slot).

Host-only keys are metadata for logs and tests (``example_id``: which meshes a step saw); they never
go to the device.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sato_jax.tokenizer import vocab


@dataclasses.dataclass(frozen=True)
class ArraySpec:
    """One batch entry: its shape, dtype, the value of its padding, and whether it stays on the host."""

    shape: tuple[int, ...]
    dtype: np.dtype
    pad_value: int | float | bool
    host_only: bool = False


def batch_spec(
    batch_size: int, window: int, num_points: int, *, pack: bool = False, pack_slots: int = 1
) -> dict[str, ArraySpec]:
    """Key → :class:`ArraySpec` of one training batch (module docstring); ``pack_slots`` only matters
    with ``pack``. Eval batches are never packed: describe them with ``pack=False``."""
    tokens = (batch_size, window)
    per_example = (batch_size, pack_slots) if pack else (batch_size,)
    spec = {
        "inputs": ArraySpec(tokens, np.dtype(np.int32), vocab.PAD),
        "targets": ArraySpec(tokens, np.dtype(np.int32), vocab.PAD),
        "loss_mask": ArraySpec(tokens, np.dtype(bool), False),
        "points": ArraySpec((*per_example, num_points, 6), np.dtype(np.float32), 0.0),
        "example_id": ArraySpec(per_example, np.dtype(np.int32), -1, host_only=True),
    }
    if pack:
        spec["segment_ids"] = ArraySpec(tokens, np.dtype(np.int32), 0)
    return spec


def device_keys(*, pack: bool) -> tuple[str, ...]:
    """The keys of a (packed) batch that go to the device: all but the host-only metadata."""
    return tuple(key for key, array in batch_spec(1, 1, 1, pack=pack).items() if not array.host_only)


def is_packed(batch: dict) -> bool:
    """Whether ``batch`` is a packed one (it carries ``segment_ids``)."""
    return "segment_ids" in batch


def padding_batch(spec: dict[str, ArraySpec]) -> dict[str, np.ndarray]:
    """Fresh arrays of ``spec``, every entry its padding value (an all-padding batch)."""
    return {key: np.full(array.shape, array.pad_value, array.dtype) for key, array in spec.items()}


def padding_row(window: int, num_points: int) -> dict[str, np.ndarray]:
    """One all-padding row of an unpacked batch: PAD tokens, loss_mask False, zero points,
    example_id −1 (the shapes of one example: (W,), (W,), (W,), (P, 6), ())."""
    return {key: value[0] for key, value in padding_batch(batch_spec(1, window, num_points)).items()}
