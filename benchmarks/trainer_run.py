"""Run ``python -m sato_jax.train`` as a subprocess for the end-to-end benchmarks (overfit, generalize)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

# XLA:CPU mallocs every step's temporaries and glibc serves the large ones with fresh mmaps of 4 KiB
# pages; this tunable (read at process start) lets malloc use transparent huge pages (kernel THP
# mode "madvise" or "always"). The generalisation config's packed step: 20.9M → 2.4M minor faults
# in 61 steps, 2.06 → 1.74 s per step at the median (docs/generalization.md, run 6).
HUGEPAGE_TUNABLE = "glibc.malloc.hugetlb=1"


def hugepage_env(env: dict | None = None) -> dict:
    """``env`` (default: this process's environment) with :data:`HUGEPAGE_TUNABLE` appended to
    ``GLIBC_TUNABLES`` (kept if already there)."""
    env = dict(os.environ if env is None else env)
    tunables = [t for t in env.get("GLIBC_TUNABLES", "").split(":") if t]
    if HUGEPAGE_TUNABLE not in tunables:
        tunables.append(HUGEPAGE_TUNABLE)
    env["GLIBC_TUNABLES"] = ":".join(tunables)
    return env


def add_hugepage_flag(parser, help_target: str = "the worker processes") -> None:
    """``--malloc-hugepages on|off`` (default on): run ``help_target`` with :func:`hugepage_env`."""
    parser.add_argument(
        "--malloc-hugepages",
        choices=("on", "off"),
        default="on",
        help=f"run {help_target} with GLIBC_TUNABLES={HUGEPAGE_TUNABLE} (transparent huge pages for "
        "malloc: far fewer page faults per XLA:CPU step; see benchmarks/train.py's docstring); "
        "off = the environment as it is",
    )


def run_trainer(
    config: str,
    workdir: str,
    overrides=(),
    *,
    no_progress: bool = False,
    minutes: float | None = None,
    hugepages: bool = True,
) -> tuple[float, bool]:
    """Train; return (seconds, stopped by the ``minutes`` cap). Exit with a one-line error on failure.

    The trainer's log lines go to stderr so that stdout carries only the benchmark's JSON lines.
    Past ``minutes`` the trainer gets SIGTERM: it saves a checkpoint and stops (sato_jax.training.preemption).
    ``hugepages``: the trainer's malloc on transparent huge pages (:func:`hugepage_env`; same losses,
    a faster CPU step).
    """
    cmd = [sys.executable, "-m", "sato_jax.train", "--config", config, "--workdir", workdir]
    for item in overrides:
        cmd += ["--set", item]
    if no_progress:
        cmd.append("--no-progress")
    print("+ " + " ".join(cmd), file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=sys.stderr, env=hugepage_env() if hugepages else None)
    capped = False
    try:
        proc.wait(timeout=None if minutes is None else minutes * 60)
    except subprocess.TimeoutExpired:
        capped = True
        print(f"training hit the {minutes:g}-minute cap: asking it to save and stop", file=sys.stderr)
        proc.send_signal(signal.SIGTERM)
        proc.wait()
    if proc.returncode != 0:
        raise SystemExit(f"error: training failed with exit status {proc.returncode}")
    return time.perf_counter() - t0, capped
