"""One-command accelerator check: the paper-scale train step and the sampler on this machine's devices.

    python -m benchmarks.accelerator [--config sato_0p5b] [--steps 3] [--sample-tokens 1024]
                                     [--sample-repeats 3] [--tiny]

Prints one strict-JSON object per line (``benchmarks.jsonl.emit``: a non-finite number is null,
named in ``"non_finite"``):

* ``{"name": "accelerator", "backend", "device_kind", "devices", "peak_bf16_flops_per_s",
  "peak_source" | "peak_reason"}`` — the card and its dense bf16 peak from a table of known
  parts (``sato_jax.training.device_peaks``: H100 / H200 SXM 989 TFLOP/s, H100 PCIe 756, B200
  2,250, A100 312, TPU v4 275, v5e 197, v5p 459, v6e 918);
  unknown parts (and CPUs) get ``null`` and a reason;
* ``{"name": "accelerator_train_step", "config", "batch", "window", "num_points", "step_time_s"
  (median of ``--steps`` ≥ 3 after one untimed run, with min / max), "tokens_per_s",
  "model_flops_per_step", "mfu" (model FLOPs / step time / (peak × devices); null + reason
  without a known peak), "memory": device.memory_stats() after the steps (bytes_in_use,
  peak_bytes_in_use, bytes_limit; null + reason where the backend has none), ...}`` — the real
  jitted train step (``benchmarks.train.bench_config``: AdamW, remat, data parallel over the
  devices, one window per device) of ``configs/<config>.yaml`` (default the 0.5B model,
  window 9216, 81,920 points);
* ``{"name": "accelerator_sampler", "tokens", "seconds_median", "seconds_min", "seconds_max",
  "tokens_per_s", ...}`` — batch-1 ``sato_jax.sampling.Sampler.generate`` of ``--sample-tokens``
  tokens (grammar on, all steps run), with random parameters: the first call (it compiles) is
  reported as ``first_call_s``, then ``--sample-repeats`` (≥ 3) timed calls; ``tokens_per_s`` is
  from the median.

On a CPU (no accelerator) it runs automatically at tiny size (``configs/tiny.yaml``, window 64,
64 points, 32 sampled tokens) — the fallback the tests exercise; ``--tiny`` forces that anywhere.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from benchmarks.jsonl import emit
from benchmarks.timing import require_repeats, time_runs
from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.training.device_peaks import device_peak

TINY = {"config": "tiny", "window": 64, "points": 64, "sample_tokens": 32}


def peak_for(backend: str, device_kind: str) -> dict:
    """{"peak_bf16_flops_per_s", "peak_source"} or a null peak with "peak_reason"."""
    if backend == "cpu":
        return {"peak_bf16_flops_per_s": None, "peak_reason": "no bf16 peak is tabled for CPUs"}
    row = device_peak(device_kind)
    if row is not None:
        return {"peak_bf16_flops_per_s": row.bf16_flops_per_s, "peak_source": row.source}
    return {
        "peak_bf16_flops_per_s": None,
        "peak_reason": f"device kind {device_kind!r} is not in the peak table",
    }


def memory_in_use(device) -> dict:
    """The allocator's counters of ``device`` (bytes), or nulls and the reason."""
    try:
        stats = device.memory_stats()
    except Exception as err:  # some backends raise instead of returning None
        stats, reason = None, f"memory_stats() failed: {err}"
    else:
        reason = "the backend reports no memory_stats()"
    if not stats:
        return {"bytes_in_use": None, "peak_bytes_in_use": None, "bytes_limit": None, "reason": reason}
    keys = ("bytes_in_use", "peak_bytes_in_use", "bytes_limit")
    return {k: int(stats[k]) if k in stats else None for k in keys}


def train_step(config: str, steps: int, window: int | None, points: int | None, peak: float | None) -> dict:
    import jax

    from benchmarks.train import bench_config

    row, _ = bench_config(config, steps, jax.device_count(), window, points)
    # NaN without XLA's count: emit writes it (like a non-finite loss) as null, named in "non_finite"
    flops = row.pop("model_flops_per_step")
    out = {"name": "accelerator_train_step", **row, "model_flops_per_step": flops}
    if peak is None or not math.isfinite(flops):
        out["mfu"] = None
        out["mfu_reason"] = "no known bf16 peak for this device" if peak is None else "no FLOP count from XLA"
    else:
        out["mfu"] = flops / row["step_time_s"] / (peak * jax.device_count())
    out["memory"] = memory_in_use(jax.devices()[0])
    return out


def sampler_run(config: str, tokens: int, num_points: int | None, repeats: int = 3) -> dict:
    import jax
    import numpy as np

    from sato_jax.config import load_config
    from sato_jax.model.testing import quick_params
    from sato_jax.sampling.sampler import Sampler

    cfg = load_config(f"configs/{config}.yaml")
    num_points = num_points or cfg.data.num_points
    params = quick_params(cfg.model)
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-0.5, 0.5, (1, num_points, 3))
    points = np.concatenate([xyz, xyz / np.linalg.norm(xyz, axis=-1, keepdims=True)], -1).astype(np.float32)
    sampler = Sampler(cfg.model)

    def run():
        out = sampler.generate(params, points, max_tokens=tokens, stop_when_done=False)
        jax.block_until_ready(out.tokens)
        return out

    start = time.perf_counter()
    run()  # the warm-up: compiles
    first_s = time.perf_counter() - start
    runs = time_runs(run, repeats, warmup=0)
    seconds, out = runs.wall_stats, runs.result
    generated = int(np.asarray(out.tokens).shape[1]) - 1  # every step runs (stop_when_done=False)
    return {
        "name": "accelerator_sampler",
        "config": config,
        "batch": 1,
        "num_points": num_points,
        "tokens": generated,
        "first_call_s": round(first_s, 3),
        "repeats": repeats,
        **seconds.fields("seconds"),
        "tokens_per_s": generated / seconds.median,
        "memory": memory_in_use(jax.devices()[0]),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.accelerator",
        description=__doc__.split("\n\n")[0],
        formatter_class=DefaultsHelpFormatter,
    )
    parser.add_argument("--config", default="sato_0p5b", help="configs/<name>.yaml (default sato_0p5b)")
    parser.add_argument("--steps", type=int, default=3, help="timed train steps (>= 3)")
    parser.add_argument(
        "--sample-tokens", type=int, default=1024, help="tokens each timed sampler call generates"
    )
    parser.add_argument("--sample-repeats", type=int, default=3, help="timed sampler calls (>= 3)")
    parser.add_argument("--window", type=int, default=0, help="0 = the config's data.window")
    parser.add_argument("--points", type=int, default=0, help="0 = the config's data.num_points")
    parser.add_argument("--tiny", action="store_true", help="tiny config (automatic on CPU)")
    parser.add_argument("--skip-sampler", action="store_true", help="time the train step only")
    args = parser.parse_args(argv)
    require_repeats(parser, args.steps, "--steps")
    require_repeats(parser, args.sample_repeats, "--sample-repeats")

    import jax

    device = jax.devices()[0]
    backend, kind = jax.default_backend(), device.device_kind
    tiny = args.tiny or backend == "cpu"
    if tiny:
        args.config, args.window, args.points = TINY["config"], TINY["window"], TINY["points"]
        args.sample_tokens = min(args.sample_tokens, TINY["sample_tokens"])
    peak = peak_for(backend, kind)
    emit(
        {
            "name": "accelerator",
            "backend": backend,
            "device_kind": kind,
            "devices": jax.device_count(),
            "tiny": tiny,
            **peak,
        }
    )
    emit(
        train_step(
            args.config, args.steps, args.window or None, args.points or None, peak["peak_bf16_flops_per_s"]
        )
    )
    if not args.skip_sampler:
        emit(sampler_run(args.config, args.sample_tokens, args.points or None, args.sample_repeats))
    return 0


if __name__ == "__main__":
    sys.exit(main())
