"""The benchmarks' one timing rule: warm up, time >= 3 runs, report the median with min / max.

``time_runs`` times one thing; ``time_interleaved`` times two or more side by side (a, b, a, b, ...)
so that load changes on a shared CPU hit all of them alike. ``Stats.fields`` names the figures
``<name>_median``, ``<name>_min``, ``<name>_max``. A ratio of two things is computed from their
medians, measured in the same run.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

MIN_REPEATS = 3


class Stats(NamedTuple):
    median: float
    min: float
    max: float

    def fields(self, name: str, ndigits: int | None = None) -> dict:
        """``{name_median, name_min, name_max}``, rounded to ``ndigits`` when given."""
        r = (lambda x: x) if ndigits is None else (lambda x: round(x, ndigits))
        return {f"{name}_median": r(self.median), f"{name}_min": r(self.min), f"{name}_max": r(self.max)}


def stats(values) -> Stats:
    """Median, min and max of at least ``MIN_REPEATS`` values."""
    values = list(values)
    if len(values) < MIN_REPEATS:
        raise ValueError(f"need >= {MIN_REPEATS} values for a median with min / max, got {len(values)}")
    return Stats(statistics.median(values), min(values), max(values))


def check_repeats(repeats: int) -> None:
    if repeats < MIN_REPEATS:
        raise ValueError(f"repeats must be >= {MIN_REPEATS}, got {repeats}")


def require_repeats(parser, value: int, flag: str = "--repeats") -> None:
    """``parser.error`` (exit status 2) unless ``value`` >= 3."""
    if value < MIN_REPEATS:
        parser.error(
            f"{flag} must be >= {MIN_REPEATS} (the median of at least {MIN_REPEATS} timed runs is "
            f"reported, with min and max), got {value}"
        )


@dataclass
class Runs:
    """Per timed run: wall seconds, process CPU seconds (all threads), and fn's result."""

    wall: list[float]
    cpu: list[float]
    results: list[Any]

    @property
    def result(self):
        return self.results[-1]

    @property
    def wall_stats(self) -> Stats:
        return stats(self.wall)

    @property
    def cpu_stats(self) -> Stats:
        return stats(self.cpu)


def time_runs(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> Runs:
    """``warmup`` untimed calls of ``fn``, then ``repeats`` (>= 3) timed calls."""
    check_repeats(repeats)
    for _ in range(warmup):
        fn()
    wall, cpu, results = [], [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        results.append(fn())
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return Runs(wall, cpu, results)


def time_interleaved(
    fns: dict[str, Callable[[], Any]], repeats: int, warmup: int = 1
) -> dict[str, list[float]]:
    """``warmup`` untimed calls of each, then ``repeats`` (>= 3) rounds calling each in turn;
    ``{name: [wall seconds per run]}``."""
    check_repeats(repeats)
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return times
