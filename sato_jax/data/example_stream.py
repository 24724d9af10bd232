"""The example stream under both batch iterators: reads the per-example items, counts rejects.

:class:`ExampleStream` turns the Grain iterator of :class:`sato_jax.data.pipeline.ExampleFn`
items (an example, ``{"reject": reason}`` or ``{"padding": True}``) into examples, one at a time,
and owns what must survive a checkpoint besides the Grain position: the counts by reject reason
and the run of consecutive rejects. :class:`StreamBatchIterator` is the base of the batch
iterators that read it (``pipeline.MeshBatchIterator``, ``packing.PackedBatchIterator``): they
take examples with ``next(self.stream)`` and share its counts, state and ``close()``.
"""

from __future__ import annotations

import logging
from typing import Any

import grain
import numpy as np

from sato_jax.data.filters import empty_counts
from sato_jax.data.sources import AllRejectedError

log = logging.getLogger(__name__)


class ExampleStream(grain.DatasetIterator):
    """Accepted examples of ``parent`` in order; rejects dropped (train) or turned into padding (eval).

    Yields one example per ``next``: {inputs, targets int32 (W,), loss_mask bool (W,), points
    float32 (P, 6), example_id int32 ()}, or ``padding`` (the same shapes, see
    :func:`sato_jax.data.batch.padding_row`) for a padding item, and for a reject when
    ``pad_rejects``. Raises StopIteration when ``parent`` ends, AllRejectedError after
    ``max_consecutive_rejects`` rejects in a row. State: {"parent", "counts", "consecutive"}.
    """

    def __init__(
        self,
        parent: grain.DatasetIterator,
        *,
        padding: dict[str, np.ndarray],
        pad_rejects: bool,
        max_consecutive_rejects: int,
    ):
        super().__init__(parent)
        self._padding, self._pad_rejects = padding, pad_rejects
        self._max_consecutive = max_consecutive_rejects
        self._counts = empty_counts()
        self._consecutive = 0

    @property
    def counts(self) -> dict[str, int]:
        """Examples accepted and rejected (by reason) since the start; a copy."""
        return dict(self._counts)

    def __next__(self) -> dict[str, np.ndarray]:
        while True:
            item = next(self._parent)
            if "padding" in item:
                return self._padding
            if "warning" in item:  # a reject's reason, or faces an accepted mesh's reader skipped
                log.warning("%s", item["warning"])
            if "reject" not in item:
                self._consecutive = 0
                self._counts["accepted"] += 1
                return item
            self._counts[item["reject"]] = self._counts.get(item["reject"], 0) + 1
            if self._pad_rejects:
                return self._padding
            self._consecutive += 1
            if self._consecutive >= self._max_consecutive:
                counts = {k: v for k, v in self._counts.items() if v}
                raise AllRejectedError(
                    f"data: {self._consecutive} examples in a row were rejected: no mesh of this "
                    f"process's shard passes data.filters (counts so far: {counts}); relax the "
                    "filters or give more meshes"
                )

    def get_state(self) -> dict[str, Any]:
        return {
            "parent": self._parent.get_state(),
            "counts": dict(self._counts),
            "consecutive": self._consecutive,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        self._parent.set_state(state["parent"])
        self._counts = {**empty_counts(), **{k: int(v) for k, v in state["counts"].items()}}
        self._consecutive = int(state["consecutive"])


class StreamBatchIterator(grain.DatasetIterator):
    """Base of a batch iterator over an :class:`ExampleStream` (subclasses write ``__next__``).

    ``stream``: the examples to batch. ``counts``, ``get_state`` / ``set_state`` (the stream's
    state) and ``close()`` are the stream's; a context manager that closes it (stops worker
    processes) on exit.
    """

    def __init__(self, stream: ExampleStream):
        super().__init__(stream)
        self.stream = stream

    @property
    def counts(self) -> dict[str, int]:
        """Examples accepted / rejected by reason since the start (checkpointed with the state)."""
        return self.stream.counts

    def get_state(self) -> dict[str, Any]:
        return self.stream.get_state()

    def set_state(self, state: dict[str, Any]) -> None:
        self.stream.set_state(state)

    def __enter__(self) -> StreamBatchIterator:
        return self

    def __exit__(self, *exc) -> None:
        # Stops prefetch threads / worker processes now rather than at interpreter shutdown.
        self.close()
