"""Run ``python -m sato_jax.train`` as a subprocess for the end-to-end benchmarks (overfit, generalize)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time


def run_trainer(
    config: str, workdir: str, overrides=(), *, no_progress: bool = False, minutes: float | None = None
) -> tuple[float, bool]:
    """Train; return (seconds, stopped by the ``minutes`` cap). Exit with a one-line error on failure.

    The trainer's log lines go to stderr so that stdout carries only the benchmark's JSON lines.
    Past ``minutes`` the trainer gets SIGTERM: it saves a checkpoint and stops (sato_jax.training.preemption).
    """
    cmd = [sys.executable, "-m", "sato_jax.train", "--config", config, "--workdir", workdir]
    for item in overrides:
        cmd += ["--set", item]
    if no_progress:
        cmd.append("--no-progress")
    print("+ " + " ".join(cmd), file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=sys.stderr)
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
