"""Training feedback: ``metrics.jsonl`` + TensorBoard events (process 0 only) and a tqdm bar."""

from __future__ import annotations

import json
import math
import os
from typing import Any

import tqdm


def strict_record(record: dict) -> dict:
    """``record`` as plain Python scalars fit for strict JSON (``allow_nan=False``).

    NumPy / JAX scalars become Python numbers. A NaN or ±inf float becomes ``None`` (JSON ``null``,
    so a numeric field keeps its type) and its key is listed in ``"non_finite"``, as
    ``benchmarks/jsonl.py`` writes benchmark lines: ``{"step": 3, "eval_loss": null,
    "non_finite": ["eval_loss"]}``. The field is absent when every value is finite.
    """
    out: dict[str, Any] = {}
    non_finite: list[str] = []
    for key, value in record.items():
        if hasattr(value, "item"):
            value = value.item()
        if isinstance(value, dict):  # a group (goodput shares): its own non-finite names stay inside
            value = strict_record(value)
        if isinstance(value, float) and not math.isfinite(value):
            value = None
            non_finite.append(key)
        out[key] = value
    if non_finite:
        out["non_finite"] = [*out.get("non_finite", []), *non_finite]
    return out


class MetricsLog:
    """Appends one JSON object per record to ``WORKDIR/metrics.jsonl`` and mirrors scalars to TensorBoard.

    Only the writing process (``enabled=True``, i.e. process 0) touches the files; the others
    make no-op calls so the training loop stays the same on every process.
    """

    def __init__(self, workdir: str, enabled: bool, tensorboard: bool = True, resumed_at: int | None = None):
        """``resumed_at``: the checkpoint step a resumed run continues from. Records after it (the
        steps the interrupted run logged past its last checkpoint, which this run logs again) are
        dropped from metrics.jsonl, and TensorBoard is told to purge its events after that step, so
        each step appears once."""
        self.enabled = enabled
        self._jsonl = None
        self._tb = None
        if not enabled:
            return
        os.makedirs(workdir, exist_ok=True)
        path = os.path.join(workdir, "metrics.jsonl")
        if resumed_at is not None:
            truncate_after(path, resumed_at)
        self._jsonl = open(path, "a")
        if tensorboard:
            from tensorboardX import SummaryWriter  # imported lazily: it is slow to import

            purge = None if resumed_at is None else resumed_at + 1
            self._tb = SummaryWriter(os.path.join(workdir, "tensorboard"), purge_step=purge)

    def write(self, record: dict) -> None:
        """``record`` must hold ``step``; it is written by :func:`strict_record` (a non-finite value
        as null), and its finite numeric entries become TensorBoard scalars, a group's as
        ``group/key`` (a non-finite one is not sent to TensorBoard)."""
        if not self.enabled:
            return
        record = strict_record(record)
        self._jsonl.write(json.dumps(record, allow_nan=False) + "\n")
        self._jsonl.flush()
        if self._tb is not None:
            for key, value in scalars(record):
                self._tb.add_scalar(key, value, record["step"])
            self._tb.flush()  # a SIGKILL must not lose what was logged before it

    def close(self) -> None:
        if self._jsonl is not None:
            self._jsonl.close()
            self._jsonl = None
        if self._tb is not None:
            self._tb.close()
            self._tb = None


def scalars(record: dict, prefix: str = ""):
    """(name, number) of each numeric entry of ``record`` but ``step``; a group's entries (a dict:
    ``goodput``) as ``group/key`` (TensorBoard's ``goodput/step``)."""
    for key, value in record.items():
        if isinstance(value, dict):
            yield from scalars(value, f"{prefix}{key}/")
        elif (prefix or key != "step") and isinstance(value, (int, float)) and not isinstance(value, bool):
            yield prefix + key, value


def truncate_after(path: str, step: int) -> int:
    """Drop the records of ``path`` (metrics.jsonl) with ``"step" > step`` and a torn last line.

    Rewritten through a temporary file and ``os.replace`` (nothing lost if killed meanwhile).
    Returns the number of lines dropped; a missing file is left missing.
    """
    if not os.path.exists(path):
        return 0
    kept, dropped = [], 0
    with open(path) as f:
        for line in f:
            try:
                record = json.loads(line) if line.endswith("\n") else None
            except ValueError:
                record = None
            if isinstance(record, dict) and isinstance(record.get("step"), int) and record["step"] <= step:
                kept.append(line)
            else:
                dropped += 1
    if dropped:
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            f.writelines(kept)
        os.replace(tmp, path)
    return dropped


def make_progress_bar(total: int, initial: int, enabled: bool) -> tqdm.tqdm:
    """A step bar (rate, ETA) on a terminal; hidden when stderr is not a TTY or ``enabled`` is False."""
    return tqdm.tqdm(
        total=total,
        initial=initial,
        unit="step",
        dynamic_ncols=True,
        disable=None if enabled else True,  # None: tqdm hides itself when not on a TTY
    )
