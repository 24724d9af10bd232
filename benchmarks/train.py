"""Train-step benchmark: tokens/s and model-FLOPs utilization (MFU) against the measured matmul peak.

    python -m benchmarks.train [--configs tiny small] [--steps 5] [--batch 8] [--window 512]
                               [--points 1024] [--devices 1 8]      (0 = the config's value)

Prints one JSON object per line:

* per config and device count, ``{"name": "train_step", "config", "devices", "tokens_per_s",
  "step_time_s" (median), "step_time_min_s", "step_time_max_s", "model_flops_per_step",
  "xla_forward_flops_x3", "hardware_flops_per_step", "peak_flops_per_s" (best reading), "peak_median_flops_per_s",
  "peak_readings", "peak_spread",
  "disturbed", "mfu", ...}``.

The matmul peak (the best float32 [N, N] @ [N, N] rate of this process, 2·N³ FLOPs per product:
``sato_jax.training.device_peaks.measure_matmul_peak``, which the trainer's CPU MFU uses too) is
read before the first timed step, between every two timed steps and after the last, so the peak
and the steps see the same machine. ``mfu`` divides by the best reading (the trainer's CPU peak is
likewise the best of its products, read once per process); ``peak_spread`` is
(max − min) / median of the readings, and a run whose readings spread more than 15 % is marked
``"disturbed": true``: another job shared the CPU, and its step time is not the machine's.

FLOPs formula: ``model_flops_per_step`` is ``sato_jax.model.flops.model_flops_per_step`` (the
count the trainer's logged MFU uses: 3 × the forward's matmuls and attention pairs, each hourglass
level at its own length, no remat recompute); ``xla_forward_flops_x3`` is 3 × XLA's FLOP count
(``compiled.cost_analysis()["flops"]``, × devices as XLA counts the per-device partitioned program;
2·m·n·k per matmul plus one per element-wise op, masked attention blocks included) of the model's
forward pass on the step's batch [B, W] tokens and [B, P, 6] points, for comparison.
``hardware_flops_per_step`` is XLA's count for the whole compiled train step (backward, AdamW and
any rematerialization included).
``mfu = model_flops_per_step / step_time_s / peak_flops_per_s`` (median step, best peak reading).

Step time is the median (with min/max) of ``--steps`` (≥ 3) timed runs of the AOT-compiled,
state-donating train step (the same jitted step as ``python -m sato_jax.train``) on one fixed
synthetic batch, after one untimed run. Device counts other than the current process's run in a subprocess with
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` (data parallel, mesh data=N). The CPU is
shared with other work: figures on a loaded machine are noisy lower bounds.

Workers run with ``GLIBC_TUNABLES=glibc.malloc.hugetlb=1`` unless ``--malloc-hugepages off``:
XLA:CPU allocates each step's temporary buffers with malloc, which serves the large ones with
fresh mmaps, so every step page-faults about 2 GB of 4 KiB pages (~500K minor faults per small-
config step); with transparent huge pages for malloc (kernel THP mode "madvise" or "always") that
drops ~7×. Export the same variable for CPU training runs (``launch/local_multihost.sh`` does).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

from benchmarks.jsonl import emit
from benchmarks.timing import require_repeats, stats
from benchmarks.trainer_run import add_hugepage_flag, hugepage_env
from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.training.device_peaks import measure_matmul_peak

DISTURBED_SPREAD = 0.15  # peak readings spreading more than this (relative to their median): disturbed


def _flops(compiled, num_devices: int) -> float:
    """Whole-program FLOPs: XLA analyses the per-device (SPMD-partitioned) module, so × devices."""
    analysis = compiled.cost_analysis()
    if isinstance(analysis, list):  # older JAX: one dict per computation
        analysis = analysis[0]
    return float(analysis.get("flops", float("nan"))) * num_devices


def bench_config(
    config: str, steps: int, batch: int | None, window: int | None, points: int | None
) -> tuple[dict, list[float]]:
    """Time the real train step of ``configs/<config>.yaml`` on all devices of this process.

    Returns the row and the matmul-peak readings taken before, between and after the timed steps.
    """
    import jax
    import numpy as np

    from sato_jax.config import load_config
    from sato_jax.model.flops import model_flops_per_step
    from sato_jax.training.device_mesh import build_device_mesh
    from sato_jax.training.loop import sato_model_parts
    from sato_jax.training.optimizer import make_lr_schedule, make_optimizer
    from sato_jax.training.sharding import batch_sharding, init_sharded_state
    from sato_jax.training.train_step import jit_train_step, make_init_state

    overrides = ["mesh.data=-1", "mesh.fsdp=1", "mesh.tensor=1"]
    if batch:
        overrides.append(f"train.batch_size={batch}")
    if window:
        overrides += [f"data.window={window}", f"model.window={window}"]
    if points:
        overrides.append(f"data.num_points={points}")
    cfg = load_config(os.path.join("configs", f"{config}.yaml"), overrides)
    mesh = build_device_mesh(cfg.mesh)
    b, w, p = cfg.train.batch_size, cfg.data.window, cfg.data.num_points
    if b % jax.device_count():
        b = jax.device_count() * max(1, b // jax.device_count())
    parts = sato_model_parts(cfg.model, mesh)
    optimizer = make_optimizer(cfg.train)
    rng = np.random.default_rng(0)
    tokens = rng.integers(0, 4800, (b, w + 1)).astype(np.int32)
    host = {
        "inputs": tokens[:, :-1],
        "targets": tokens[:, 1:],
        "loss_mask": np.ones((b, w), bool),
        "points": rng.normal(size=(b, p, 6)).astype(np.float32),
    }
    with jax.set_mesh(mesh):
        init_fn = make_init_state(parts.init, optimizer, w, p)
        state, shardings, _ = init_sharded_state(
            init_fn, parts.param_shardings, optimizer, mesh, cfg.train.seed
        )
        data_sh = batch_sharding(mesh)
        batch_arrays = {k: jax.device_put(v, data_sh) for k, v in host.items()}
        step = jit_train_step(
            parts.apply, optimizer, make_lr_schedule(cfg.train), cfg.train.grad_accum, mesh, shardings
        )
        t0 = time.perf_counter()
        compiled = step.lower(state, batch_arrays).compile()
        compile_s = time.perf_counter() - t0
        forward = (
            jax.jit(parts.apply, in_shardings=(shardings["params"], data_sh, data_sh))
            .lower(state["params"], batch_arrays["inputs"], batch_arrays["points"])
            .compile()
        )
        state, metrics = compiled(state, batch_arrays)  # untimed warm-up
        jax.block_until_ready(metrics)
        times, peaks = [], [measure_matmul_peak(devices=jax.devices())]
        for _ in range(steps):
            t0 = time.perf_counter()
            state, metrics = compiled(state, batch_arrays)
            jax.block_until_ready((state, metrics))
            times.append(time.perf_counter() - t0)
            peaks.append(measure_matmul_peak(devices=jax.devices()))
    params = sum(int(np.prod(x.shape)) for x in jax.tree.leaves(state["params"]))
    step = stats(times)
    step_time = step.median
    return {
        "config": config,
        "devices": jax.device_count(),
        "batch": b,
        "window": w,
        "num_points": p,
        "params": params,
        "compile_s": compile_s,
        "step_time_s": step_time,
        "step_time_min_s": step.min,
        "step_time_max_s": step.max,
        "timed_steps": len(times),
        "tokens_per_s": b * w / step_time,
        "model_flops_per_step": model_flops_per_step(cfg, b),
        "xla_forward_flops_x3": 3 * _flops(forward, jax.device_count()),
        "hardware_flops_per_step": _flops(compiled, jax.device_count()),
        "loss": float(metrics["loss"]),
    }, peaks


def peak_summary(readings: list[float]) -> dict:
    """The peak (the best reading), the median, spread and disturbed flag of matmul-peak readings
    (FLOP/s). The best reading, as the trainer's one reading is the best of its products: a peak is
    what the machine can do, and a lower reading is the machine busy with something else."""
    median = statistics.median(readings)
    spread = (max(readings) - min(readings)) / median
    return {
        "peak_flops_per_s": max(readings),
        "peak_median_flops_per_s": median,
        "peak_readings": readings,
        "peak_spread": spread,
        "disturbed": spread > DISTURBED_SPREAD,
    }


def run_worker(args) -> None:
    """Per config: the timed steps with peak readings interleaved, in this process; one JSON line."""
    for config in args.configs:
        row, readings = bench_config(config, args.steps, args.batch, args.window, args.points)
        peak = peak_summary(readings)
        mfu = row["model_flops_per_step"] / row["step_time_s"] / peak["peak_flops_per_s"]
        out = {
            "name": "train_step",
            **row,  # xla_forward_flops_x3: NaN without XLA's count, which emit writes as null
            **peak,
            "mfu": mfu,
            "glibc_tunables": os.environ.get("GLIBC_TUNABLES", ""),
        }
        emit(out)


def worker_env(devices: int | None = None, hugepages: bool = True) -> dict:
    """The environment of a benchmark worker process: the CPU backend, ``devices`` forced host
    devices (None: JAX's default), and malloc on transparent huge pages unless ``hugepages`` is off
    (see the module docstring; the tunable is read at process start, hence a fresh process)."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    if devices is not None:
        env["XLA_FLAGS"] = (
            f"--xla_force_host_platform_device_count={devices} {os.environ.get('XLA_FLAGS', '')}"
        )
    return hugepage_env(env) if hugepages else env


def add_worker_flags(parser) -> None:
    """``--malloc-hugepages on|off`` (the worker's malloc, :func:`worker_env`) and the hidden ``--worker``."""
    add_hugepage_flag(parser)
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)


def _device_count() -> int:
    import jax

    return jax.device_count()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m benchmarks.train",
        description="Train-step tokens/s and MFU vs the measured matmul peak (one JSON object per line).",
    )
    parser.add_argument("--configs", nargs="+", default=["tiny", "small"], help="config names under configs/")
    parser.add_argument(
        "--steps", type=int, default=5, help="timed steps per config, >= 3 (median, min and max reported)"
    )
    # CPU-sized shapes by default: small.yaml's own 8 x 4096 tokens with 8,192 points needs > 40 GB here.
    parser.add_argument("--batch", type=int, default=8, help="global batch (0 = the config's)")
    parser.add_argument("--window", type=int, default=512, help="tokens per example (0 = the config's)")
    parser.add_argument("--points", type=int, default=1024, help="condition points (0 = the config's)")
    parser.add_argument(
        "--devices",
        type=int,
        nargs="+",
        default=[1, 8],
        help="forced CPU device counts to compare (each in its own subprocess)",
    )
    add_worker_flags(parser)
    args = parser.parse_args(argv)
    require_repeats(parser, args.steps, "--steps")
    if args.worker:
        run_worker(args)
        return 0
    passthrough = ["--configs", *args.configs, "--steps", str(args.steps)]
    for flag, value in (("--batch", args.batch), ("--window", args.window), ("--points", args.points)):
        passthrough += [flag, str(value)]  # 0 (= the config's) too: the worker's defaults differ
    for devices in args.devices:
        env = worker_env(devices, args.malloc_hugepages == "on")
        proc = subprocess.run(
            [sys.executable, "-m", "benchmarks.train", "--worker", *passthrough], env=env, text=True
        )
        if proc.returncode:
            return proc.returncode
    return 0


if __name__ == "__main__":
    sys.exit(main())
