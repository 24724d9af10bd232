"""Goodput: where a run's wall time goes (compile, data wait, step, checkpoint, eval, other).

A :class:`GoodputLedger` adds up the seconds of each part as the run measures them; ``other`` is
the rest of the wall time (setup, restore, logging, host work between steps). Three hooks feed and
report it (``loop._train_with_standard_hooks`` places them):

* :class:`GoodputHook` (first in the list, every step): adds the seconds the loop measured for this
  step (``StepInfo.times``: blocked in the data iterator's ``next``, compiling, running the step);
* :class:`TimedHook` wraps the eval and checkpoint hooks: their (blocking) time goes to their part;
* :class:`GoodputRecordHook` (last): the accounts on record at every checkpoint step, at the last
  step and when the run stops (a record of their own where the LogHook wrote none that step), so a
  resumed run can carry them on; at the end, the one-line summary.

The train records get :meth:`GoodputLedger.record_fields` (``LogHook(fields=...)``):
``goodput`` (the six parts as cumulative shares of the wall time so far, summing to 1),
``goodput_s`` (the same in seconds), ``wall_s`` and ``lost_to_restart_s``.

A resumed run (:func:`previous_session`) carries the accounts of the record at the step it resumed
from, and counts as lost to the restart the wall time the interrupted run spent after that step (up
to its last record; what it did after that is not on record).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable, Mapping

from sato_jax.training.hooks import Hook, LogHook, StepInfo, every
from sato_jax.training.metrics_log import MetricsLog

PARTS = ("compile", "data_wait", "step", "checkpoint", "eval", "other")
MEASURED = PARTS[:-1]  # "other" is what the wall time leaves


@dataclasses.dataclass(frozen=True)
class PreviousSession:
    """What an interrupted run left on record at the step this run resumes from.

    ``seconds``: its cumulative seconds per part then; ``wall_s``: its wall time then;
    ``lost_to_restart_s``: its own lost time plus the wall time it spent past that step.
    """

    seconds: Mapping[str, float]
    wall_s: float
    lost_to_restart_s: float


class GoodputLedger:
    """Cumulative seconds per part of a run's wall time (started at ``start``, ``time.perf_counter``)."""

    def __init__(self, start: float, previous: PreviousSession | None = None):
        self.start = start
        self.previous = previous
        self.measured = {part: 0.0 for part in MEASURED}

    def add(self, part: str, seconds: float) -> None:
        self.measured[part] += seconds

    def wall_s(self, now: float | None = None) -> float:
        """Wall seconds so far, the interrupted sessions' included."""
        now = time.perf_counter() if now is None else now
        return (self.previous.wall_s if self.previous else 0.0) + now - self.start

    def seconds(self, now: float | None = None) -> dict[str, float]:
        """Seconds per part (the six of :data:`PARTS`), cumulative over the sessions."""
        carried = self.previous.seconds if self.previous else {}
        out = {part: carried.get(part, 0.0) + self.measured[part] for part in MEASURED}
        out["other"] = max(0.0, self.wall_s(now) - sum(out.values()))
        return out

    @property
    def lost_to_restart_s(self) -> float:
        return self.previous.lost_to_restart_s if self.previous else 0.0

    def record_fields(self, now: float | None = None) -> dict:
        """``goodput`` (shares, summing to 1), ``goodput_s``, ``wall_s``, ``lost_to_restart_s``."""
        now = time.perf_counter() if now is None else now
        seconds, wall = self.seconds(now), self.wall_s(now)
        total = max(sum(seconds.values()), wall, 1e-9)
        return {
            "goodput": {part: seconds[part] / total for part in PARTS},
            "goodput_s": seconds,
            "wall_s": wall,
            "lost_to_restart_s": self.lost_to_restart_s,
        }

    def summary(self, now: float | None = None) -> str:
        """``goodput: 87.1 % step, 6.0 % compile, ... of 1.2e+02 s wall[; 3.0 s lost to a restart]``."""
        fields = self.record_fields(now)
        shares = sorted(fields["goodput"].items(), key=lambda kv: (kv[0] != "step", -kv[1]))
        parts = ", ".join(f"{100 * share:.1f} % {part.replace('_', ' ')}" for part, share in shares)
        line = f"goodput: {parts} of {fields['wall_s']:.1f} s wall"
        if fields["lost_to_restart_s"]:
            line += f"; {fields['lost_to_restart_s']:.1f} s lost to a restart"
        return line


def previous_session(metrics_path: str, resumed_at: int) -> PreviousSession | None:
    """The accounts an interrupted run left in ``metrics_path`` (read before it is truncated).

    The newest record at or before ``resumed_at`` that holds ``goodput_s`` is carried on; the
    newest record after it (those the resumed run redoes) says how long the lost work took.
    None when no record holds accounts (an older workdir, or logging was off).
    """
    if not os.path.exists(metrics_path):
        return None
    kept, latest = None, None
    with open(metrics_path) as f:
        for line in f:
            try:
                record = json.loads(line)
            except ValueError:
                continue  # a torn last line
            if not isinstance(record, dict) or "wall_s" not in record or "goodput_s" not in record:
                continue
            if isinstance(record.get("step"), int) and record["step"] <= resumed_at:
                kept = record
            latest = record
    if kept is None:
        return None
    lost = float(kept.get("lost_to_restart_s") or 0.0) + max(0.0, latest["wall_s"] - kept["wall_s"])
    return PreviousSession({k: float(v) for k, v in kept["goodput_s"].items()}, kept["wall_s"], lost)


class GoodputHook(Hook):
    """Every step: adds what the loop measured for it (``info.times``) to the ledger. First in the list."""

    def __init__(self, ledger: GoodputLedger):
        self.ledger = ledger

    def run(self, info: StepInfo) -> None:
        for part, seconds in info.times.items():
            self.ledger.add(part, seconds)


class TimedHook(Hook):
    """``hook`` with its run time added to the ledger's ``part`` (``eval``, ``checkpoint``)."""

    def __init__(self, hook: Hook, ledger: GoodputLedger, part: str):
        self.hook, self.ledger, self.part = hook, ledger, part
        self.restarts_interval = hook.restarts_interval

    def due(self, info: StepInfo) -> bool:
        return self.hook.due(info)

    def run(self, info: StepInfo) -> str | None:
        t0 = time.perf_counter()
        try:
            return self.hook.run(info)
        finally:
            self.ledger.add(self.part, time.perf_counter() - t0)

    def close(self) -> None:
        self.hook.close()


class GoodputRecordHook(Hook):
    """At every checkpoint step, the last step and a stop: a goodput record unless ``log_hook`` (the
    LogHook, whose records hold the accounts) wrote one this step; the summary at the end.

    So a run resumed from any checkpoint finds the accounts at its step (:func:`previous_session`).
    Last in the list: its own record holds the step's checkpoint save (a LogHook record, written
    before the save, does not).
    """

    def __init__(
        self,
        ledger: GoodputLedger,
        log: MetricsLog,
        say: Callable[[str], None],
        checkpoint_every: int,
        log_hook: LogHook | None = None,
    ):
        self.ledger, self.log, self.say, self.checkpoint_every = ledger, log, say, checkpoint_every
        self.log_hook = log_hook

    def due(self, info: StepInfo) -> bool:
        return every(self.checkpoint_every, info.step, info.total) or info.stop_reason is not None

    def run(self, info: StepInfo) -> None:
        if self.log_hook is None or self.log_hook.last_logged != info.step:  # each step logged once
            self.log.write({"step": info.step, **self.ledger.record_fields()})
        if info.step == info.total or info.stop_reason is not None:
            self.say(self.ledger.summary())
