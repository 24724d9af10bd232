"""Sequence packing: several meshes per training row (``data.pack: true``).

Meshes much shorter than the window waste most of a padded row (the generalisation run's
meshes filled 37 % of their 512-token rows). A packed batch instead fills each row of ``window``
tokens with consecutive examples of the stream, *first fit*: an example goes into the first row of
the batch where its (input, target) pairs fit and a slot is free (``data.pack_slots`` per row);
the first example that fits no row closes the batch and waits for the next one. Each example
keeps its own window crop and point cloud.

Row layout (one row; ``align`` = the model's ``prod(shortening)``)::

    inputs / targets / loss_mask   example 1's pairs | align pad | example 2's | ... | row pad
    segment_ids                    1 1 … 1           | 1 1       | 2 2 … 2     | ... | 0 0 …

Every example starts at a multiple of ``align`` and its alignment pad keeps its segment id, so the
hourglass's pooling groups never mix two meshes (``sato_jax.model.hourglass``); pad positions carry
PAD with ``loss_mask`` False. The batch is ``sato_jax.data.batch.batch_spec(..., pack=True)``:
segment_ids int32 [B, W] (0 = row padding, s + 1 = slot s), points float32 [B, S, P, 6] (slot s's
cloud; zeros when empty), example_id int32 [B, S] (−1 = empty slot).

Checkpoint state: the example that did not fit is not stored; the state is the one taken just
before it was read, so a restored iterator reads it again (the pipeline's examples are pure
functions of their seed), and batches continue bit for bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sato_jax.data.batch import batch_spec, padding_batch
from sato_jax.data.example_stream import ExampleStream, StreamBatchIterator


def example_length(example: dict[str, np.ndarray]) -> int:
    """Number of (input, target) pairs an example holds: its last counted target + 1 (0 if none)."""
    counted = np.flatnonzero(example["loss_mask"])
    return int(counted[-1]) + 1 if len(counted) else 0


class PackedRows:
    """The rows of one packed batch under construction (``add`` until it refuses, then ``arrays``)."""

    def __init__(self, rows: int, window: int, slots: int, num_points: int, align: int):
        self.rows, self.window, self.slots, self.align = rows, window, slots, align
        self._arrays = padding_batch(batch_spec(rows, window, num_points, pack=True, pack_slots=slots))
        self.cursor = np.zeros(rows, np.int64)  # each row's next free position
        self.used = np.zeros(rows, np.int64)  # each row's slots taken

    @property
    def empty(self) -> bool:
        return not self.used.any()

    def add(self, example: dict[str, Any]) -> bool:
        """Place ``example`` (a pipeline example, padded to ``window``) in the first row with room
        for it; False (nothing changed) if no row has."""
        length = max(example_length(example), 1)
        room = (self.cursor + length <= self.window) & (self.used < self.slots)
        if not room.any():
            return False
        row = int(np.argmax(room))
        start, end, slot = int(self.cursor[row]), int(self.cursor[row]) + length, int(self.used[row])
        out = self._arrays
        for key in ("inputs", "targets", "loss_mask"):
            out[key][row, start:end] = example[key][:length]
        aligned = min(-(-end // self.align) * self.align, self.window)
        out["segment_ids"][row, start:aligned] = slot + 1
        out["points"][row, slot] = example["points"]
        out["example_id"][row, slot] = example["example_id"]
        self.cursor[row], self.used[row] = aligned, slot + 1
        return True

    def arrays(self) -> dict[str, np.ndarray]:
        """The batch (``batch_spec(rows, window, num_points, pack=True, pack_slots=slots)``)."""
        return dict(self._arrays)


class PackedBatchIterator(StreamBatchIterator):
    """Packs the training stream's examples into rows (module docstring).

    ``stream`` must drop its rejects (``pad_rejects=False``): a padding row would take a slot.
    Counts and close() are the stream's; the state is the stream's, taken before a pending example.
    """

    def __init__(
        self, stream: ExampleStream, *, batch_size: int, window: int, num_points: int, slots: int, align: int
    ):
        super().__init__(stream)
        self._shape = dict(rows=batch_size, window=window, slots=slots, num_points=num_points, align=align)
        self._pending: dict[str, Any] | None = None  # read, did not fit the last batch
        self._state_before_pending: dict[str, Any] | None = None

    def __next__(self) -> dict[str, np.ndarray]:
        rows = PackedRows(**self._shape)
        if self._pending is not None:
            rows.add(self._pending)  # an empty batch always takes it
            self._pending = self._state_before_pending = None
        while True:
            state = super().get_state()
            try:
                example = next(self.stream)
            except StopIteration:
                if rows.empty:
                    raise
                return rows.arrays()
            if not rows.add(example):
                self._pending, self._state_before_pending = example, state
                return rows.arrays()

    def get_state(self) -> dict[str, Any]:
        if self._pending is not None:
            return self._state_before_pending
        return super().get_state()

    def set_state(self, state: dict[str, Any]) -> None:
        self._pending = self._state_before_pending = None
        super().set_state(state)
