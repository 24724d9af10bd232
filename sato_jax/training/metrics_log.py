"""Training feedback: ``metrics.jsonl`` + TensorBoard events (process 0 only) and a tqdm bar."""

from __future__ import annotations

import json
import math
import os
from typing import Any

import tqdm


def _plain(value: Any) -> Any:
    """JSON-able Python scalar; non-finite floats stay readable (NaN/Infinity are valid JSON5, not JSON)."""
    if hasattr(value, "item"):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


class MetricsLog:
    """Appends one JSON object per record to ``WORKDIR/metrics.jsonl`` and mirrors scalars to TensorBoard.

    Only the writing process (``enabled=True``, i.e. process 0) touches the files; the others
    make no-op calls so the training loop stays the same on every process.
    """

    def __init__(self, workdir: str, enabled: bool, tensorboard: bool = True):
        self.enabled = enabled
        self._jsonl = None
        self._tb = None
        if not enabled:
            return
        os.makedirs(workdir, exist_ok=True)
        self._jsonl = open(os.path.join(workdir, "metrics.jsonl"), "a")
        if tensorboard:
            from tensorboardX import SummaryWriter  # imported lazily: it is slow to import

            self._tb = SummaryWriter(os.path.join(workdir, "tensorboard"))

    def write(self, record: dict) -> None:
        """``record`` must hold ``step``; other numeric entries become TensorBoard scalars."""
        if not self.enabled:
            return
        record = {k: _plain(v) for k, v in record.items()}
        self._jsonl.write(json.dumps(record) + "\n")
        self._jsonl.flush()
        if self._tb is not None:
            for key, value in record.items():
                if key != "step" and isinstance(value, (int, float)) and not isinstance(value, bool):
                    self._tb.add_scalar(key, value, record["step"])

    def close(self) -> None:
        if self._jsonl is not None:
            self._jsonl.close()
            self._jsonl = None
        if self._tb is not None:
            self._tb.close()
            self._tb = None


def make_progress_bar(total: int, initial: int, enabled: bool) -> tqdm.tqdm:
    """A step bar (rate, ETA) on a terminal; hidden when stderr is not a TTY or ``enabled`` is False."""
    return tqdm.tqdm(
        total=total,
        initial=initial,
        unit="step",
        dynamic_ncols=True,
        disable=None if enabled else True,  # None: tqdm hides itself when not on a TTY
    )
