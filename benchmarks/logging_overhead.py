"""What MFU / goodput logging costs a training run, and whether its MFU agrees with ``benchmarks.train``.

    python -m benchmarks.logging_overhead [--config small] [--steps 8] [--repeats 4]
                                          [--batch 8] [--window 512] [--points 1024]
                                          [--malloc-hugepages on|off] [--skip-bench-train]

Trains ``configs/<config>.yaml`` (in-process ``run_training``, procedural data, ``log_every=1``,
TensorBoard on, checkpoints only at the end) ``--repeats`` times with ``train.log_mfu_goodput``
on and as often off, in ABBA order (off, on, on, off, off, on, ...: a drift over the session, e.g.
a process growing, hits both sides alike). Each run's time is its steady loop: from the first
step's hooks to the last step's (``loop.run_hooks`` is wrapped to note when each step's hooks
start), so compiling and start-up do not blur it; each interval between two such notes is one
step's wall time (step, hooks, drawing the next batch). The CPU peak the MFU divides by is
measured once before the runs (the trainer caches it per process), so it is not part of either side.

The runs and the ``benchmarks.train`` comparison run in one worker process started with
``benchmarks.train``'s worker environment (CPU backend, malloc on transparent huge pages unless
``--malloc-hugepages off``), so the trainer's steps and the benchmark's see the same allocator.

Prints one JSON object per line: per run ``{"name": "logging_run", "logging": bool, "loop_s",
"step_s" (each interval), ...}``, then ``{"name": "logging_overhead", "loop_s_off_median",
"loop_s_on_median", "overhead" ((on − off) / off of the two run medians), "step_s_off_median" /
"step_s_on_median" (with min / max: every steady step of a side's runs), "overhead_per_step" (of
those medians), "mfu_logged_median" (the on runs' records after the first step),
"data_wait_share_median" (of each logged step's wall time, from the records' ``goodput_s``),
"mfu_logged_without_data_wait_median" (the logged MFU over the step time less its data wait),
"trainer_peak_flops_per_s", "bench_train_mfu" (``benchmarks.train.bench_config`` at the same
shapes, its best peak reading, as ``python -m benchmarks.train`` reports it), "bench_peak_readings",
"mfu_ratio" (logged / benchmark), "mfu_ratio_without_data_wait", "bench_disturbed"}``. The CPU is
shared: note what else ran.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

from benchmarks.jsonl import emit
from benchmarks.timing import require_repeats, stats
from benchmarks.train import add_worker_flags, worker_env
from sato_jax.cli_help import DefaultsHelpFormatter


def _overrides(args, logging: bool) -> list[str]:
    return [
        f"train.steps={args.steps}",
        f"train.batch_size={args.batch}",
        f"data.window={args.window}",
        f"model.window={args.window}",
        f"data.num_points={args.points}",
        "data.procedural.num_meshes=32",
        "train.log_every=1",
        "train.eval_every=0",
        "checkpoint.every=0",
        "mesh.data=-1",
        f"train.log_mfu_goodput={str(logging).lower()}",
    ]


def timed_run(args, logging: bool) -> dict:
    """One training run; its steady loop time (first step's hooks → last step's) and its records."""
    from sato_jax.config import load_config
    from sato_jax.training import loop

    starts: list[float] = []
    original = loop.run_hooks

    def noting(hooks, info):
        starts.append(time.perf_counter())
        return original(hooks, info)

    cfg = load_config(os.path.join("configs", f"{args.config}.yaml"), _overrides(args, logging))
    with tempfile.TemporaryDirectory() as workdir:
        loop.run_hooks = noting
        try:
            loop.run_training(cfg, workdir, progress=False, print_logs=False)
        finally:
            loop.run_hooks = original
        with open(os.path.join(workdir, "metrics.jsonl")) as f:
            records = [json.loads(line) for line in f]
    return {
        "logging": logging,
        "loop_s": starts[-1] - starts[0],
        "steps_timed": len(starts) - 1,
        "step_s": [b - a for a, b in zip(starts, starts[1:])],
        "records": records,
    }


def abba_order(repeats: int) -> list[bool]:
    """``repeats`` runs per side, logging off (False) and on (True), in ABBA order: off, on, on, off, ..."""
    pairs = [(False, True) if i % 2 == 0 else (True, False) for i in range(repeats)]
    return [logging for pair in pairs for logging in pair]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m benchmarks.logging_overhead",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument("--config", default="small", help="configs/<name>.yaml (default small)")
    parser.add_argument("--steps", type=int, default=8, help="train steps per run")
    parser.add_argument("--repeats", type=int, default=4, help="runs per side, >= 3 (ABBA order)")
    parser.add_argument("--batch", type=int, default=8, help="global batch of each train run (default 8)")
    parser.add_argument("--window", type=int, default=512, help="tokens per window (default 512)")
    parser.add_argument(
        "--points", type=int, default=1024, help="condition points per example (default 1024)"
    )
    parser.add_argument("--skip-bench-train", action="store_true", help="no benchmarks.train comparison")
    add_worker_flags(parser)
    args = parser.parse_args(argv)
    require_repeats(parser, args.repeats, "--repeats")
    if not args.worker:
        argv = [*(sys.argv[1:] if argv is None else argv), "--worker"]
        env = worker_env(None, args.malloc_hugepages == "on")
        return subprocess.run(
            [sys.executable, "-m", "benchmarks.logging_overhead", *argv], env=env
        ).returncode

    import jax

    from sato_jax.training.device_peaks import peak_per_device

    device = jax.devices()[0]
    trainer_peak = peak_per_device(device.device_kind, device.platform, jax.local_device_count())  # cached
    runs = {False: [], True: []}
    for logging in abba_order(args.repeats):
        run = timed_run(args, logging)
        runs[logging].append(run)
        emit(
            {"name": "logging_run", "config": args.config, **{k: v for k, v in run.items() if k != "records"}}
        )
    off = statistics.median(r["loop_s"] for r in runs[False])
    on = statistics.median(r["loop_s"] for r in runs[True])
    step_off = stats(s for r in runs[False] for s in r["step_s"])
    step_on = stats(s for r in runs[True] for s in r["step_s"])
    mfus = [rec["mfu"] for r in runs[True] for rec in r["records"] if "loss" in rec and rec["step"] > 1]
    compute_mfus, wait_shares = [], []
    for r in runs[True]:
        train = [rec for rec in r["records"] if "loss" in rec]
        for before, rec in zip(train, train[1:]):  # log_every=1: one step per interval
            wait = rec["goodput_s"]["data_wait"] - before["goodput_s"]["data_wait"]
            compute_mfus.append(rec["mfu"] * rec["step_time_s"] / max(rec["step_time_s"] - wait, 1e-9))
            wait_shares.append(wait / rec["step_time_s"])
    out = {
        "name": "logging_overhead",
        "config": args.config,
        "batch": args.batch,
        "window": args.window,
        "num_points": args.points,
        "steps": args.steps,
        "repeats": args.repeats,
        "loop_s_off_median": off,
        "loop_s_on_median": on,
        "overhead": (on - off) / off,
        **step_off.fields("step_s_off"),
        **step_on.fields("step_s_on"),
        "overhead_per_step": (step_on.median - step_off.median) / step_off.median,
        "glibc_tunables": os.environ.get("GLIBC_TUNABLES", ""),
        "mfu_logged_median": statistics.median(mfus),
        "trainer_peak_flops_per_s": trainer_peak.flops_per_s,  # read once, before the runs
        # The logged step time is the interval's wall time: the in-process input pipeline's time
        # (goodput's data_wait) is in it, while benchmarks.train times the step on one fixed batch.
        "data_wait_share_median": statistics.median(wait_shares),
        "mfu_logged_without_data_wait_median": statistics.median(compute_mfus),
    }
    if not args.skip_bench_train:
        from benchmarks.train import bench_config, peak_summary

        row, readings = bench_config(args.config, 5, args.batch, args.window, args.points)
        peak = peak_summary(readings)
        bench_mfu = row["model_flops_per_step"] / row["step_time_s"] / peak["peak_flops_per_s"]
        out.update(
            bench_train_mfu=bench_mfu,
            bench_train_step_time_s=row["step_time_s"],
            bench_peak_flops_per_s=peak["peak_flops_per_s"],  # its best reading, as benchmarks.train
            bench_peak_readings=peak["peak_readings"],
            loop_step_s_off_median=off / max(args.steps - 1, 1),
            bench_disturbed=peak["disturbed"],
            mfu_ratio=out["mfu_logged_median"] / bench_mfu,
            mfu_ratio_without_data_wait=out["mfu_logged_without_data_wait_median"] / bench_mfu,
        )
    emit(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
