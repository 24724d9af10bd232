"""Sampler benchmarks: cached vs full-prefix recomputation, throughput, cache memory, bandwidth bound.

    python -m benchmarks.sampler [--configs tiny,small] [--lengths 1024,4096] [--batches 1,8] [--quick]
        [--sections cached_vs_full,throughput,flat] [--repeats 3]

Every timed figure is one untimed run of the same executable (the first also compiles), then
``--repeats`` (>= 3; alias ``--runs``) timed runs, reported as ``<name>_median`` / ``_min`` /
``_max`` (``benchmarks.timing``); ratios are computed from medians of the same run.

One strict-JSON object per line on stdout (no NaN / Infinity):

* ``copy_bandwidth``: bytes/s moved by a jitted 256 MB array copy (read + write counted).
* ``cached_vs_full`` (per config and length L): ``cached_tokens_per_s`` — the jitted sampler
  generating L tokens at batch 1 (grammar on, run to L); ``full_tokens_per_s`` — sampling by a full
  decoder forward over the whole prefix at every step, L / Σ_t time(forward of t tokens), the sum
  integrated piecewise-linearly from the median times of forwards at a few prefix lengths (timing
  all L forwards would take hours at 4K on a CPU); ``speedup`` = cached median / full.
* ``throughput`` (config × batch): tokens/s over all rows, ms per decode step.
* ``cache_memory`` (config): KV-cache bytes at the sliding window (past the window the cache size
  is fixed) and parameter bytes.
* ``bandwidth_bound`` (config, batch 1): bytes a decode step must read (parameters of the levels
  that run, their caches, cross-attention K/V; averaged over the super-step), the median copy
  bandwidth, the bound = bytes / bandwidth, the median step time and their ratio.
* ``sliding_window_flat`` (config, batch 1): the sampler with its default per-depth windows (what
  each depth saw in training, ``ceil(model.window / P_d)``) run to ``3 × model.window`` tokens and
  ``--flat-chunks`` chunks further; ms per token of each chunk wholly past ``3 × window``, per run
  (one warm-up run of the same executable first, then ``--repeats`` timed runs); ``max_over_min`` —
  max / min over those chunks — as the median, min and max over the runs (target ≤ 1.3).

Random (untrained) parameters: speed does not depend on the values. Model params are float32.
"""

from __future__ import annotations

import argparse
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import sato_jax.model as model_lib
from benchmarks.jsonl import emit
from benchmarks.timing import Stats, require_repeats, stats, time_runs
from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.config import load_config
from sato_jax.sampling.cache import bytes_read_per_token, cache_nbytes, make_cache_spec
from sato_jax.sampling.sampler import Sampler

CONFIGS = {"tiny": "configs/tiny.yaml", "small": "configs/small.yaml"}


def random_params(cfg, seed=0):
    rng = np.random.default_rng(seed)
    shapes = model_lib.param_shapes(cfg)
    return jax.tree.map(lambda s: jnp.asarray(rng.normal(size=s.shape) * 0.05, s.dtype), shapes)


def condition_points(cfg, batch, num_points, seed=0):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-0.5, 0.5, (batch, num_points, 3))
    normals = xyz / np.linalg.norm(xyz, axis=-1, keepdims=True)
    return np.concatenate([xyz, normals], axis=-1).astype(np.float32)


def nbytes(tree) -> int:
    return int(sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree)))


def copy_bandwidth(megabytes: int = 256, repeats: int = 5) -> Stats:
    """Bytes/s moved by a jitted array copy (read + write counted): median, min, max over
    ``repeats`` runs after one untimed run (which also compiles)."""
    x = jnp.ones((megabytes * 2**20 // 4,), jnp.float32)
    copy = jax.jit(lambda a: a * 1.0001)
    runs = time_runs(lambda: jax.block_until_ready(copy(x)), repeats)
    return stats(2 * x.nbytes / t for t in runs.wall)


def timed_generate(sampler, params, points, tokens, repeats, **kwargs) -> tuple:
    """One untimed ``cached_run`` (the warm-up; it compiles), then ``repeats`` timed ones:
    (warm-up output, [timed outputs]); each carries its own decode-loop ``seconds`` (compile and
    prefill excluded) and ``compile_seconds``."""
    first = cached_run(sampler, params, points, tokens, **kwargs)
    runs = time_runs(lambda: cached_run(sampler, params, points, tokens, **kwargs), repeats, warmup=0)
    return first, runs.results


def cached_run(sampler, params, points, tokens, chunk=256, window="model"):
    out = sampler.generate(
        params, points, max_tokens=tokens, stop_when_done=False, chunk_tokens=chunk, sliding_window=window
    )
    return out


def full_forward_seconds(fns, params, cond, length, repeats: int) -> Stats:
    """Seconds of one jitted full decoder forward over ``length`` tokens: one untimed run
    (compiles), then ``repeats`` timed runs; median, min, max."""
    tokens = jnp.zeros((cond.shape[0], length), jnp.int32)
    run = jax.jit(lambda p, t, c: fns.decode_tokens(p, t, c)[:, -1])
    return time_runs(lambda: jax.block_until_ready(run(params, tokens, cond)), repeats).wall_stats


def integrated_full_seconds(samples: dict[int, float], length: int) -> float:
    """Σ_{t=1..L} time(t) by linear interpolation of measured (t, time) through (0, 0)."""
    xs = np.array([0] + sorted(samples))
    ys = np.array([0.0] + [samples[t] for t in sorted(samples)])
    return float(np.interp(np.arange(1, length + 1), xs, ys).sum())


def sliding_window_flat(name, cfg, params, points, window, args) -> None:
    """Per-token time of the chunks past 3 × window, default per-depth windows (the record above)."""
    cfg = dataclasses.replace(cfg, window=window)
    sampler = Sampler(cfg)
    spec = make_cache_spec(cfg, 1, 1 + 4 * window)
    chunk = -(-min(256, max(window // 4, 16)) // spec.superstep) * spec.superstep
    start = 3 * window
    tokens = -(-start // chunk) * chunk + args.flat_chunks * chunk  # whole chunks past 3 × window

    def run():
        out = cached_run(sampler, params, points, tokens, chunk=chunk)
        ends = np.cumsum([n for n, _ in out.chunk_times])  # tokens generated after each chunk
        ms = [1e3 * s / n for n, s in out.chunk_times]
        inside = [m for (n, _), end, m in zip(out.chunk_times, ends, ms) if n == chunk and end <= window]
        return [m for (n, _), end, m in zip(out.chunk_times, ends, ms) if end - n >= start], inside, out

    runs = time_runs(run, args.repeats).results  # warm-up first: the same executables
    per_run = [per_chunk for per_chunk, _, _ in runs]
    ratios = [max(per_chunk) / min(per_chunk) for per_chunk in per_run]
    inside = [m for _, chunks, _ in runs for m in chunks]
    out = runs[0][2]
    emit(
        name="sliding_window_flat",
        config=name,
        batch=1,
        window=window,
        windows_per_depth=list(make_cache_spec(cfg, 1, 1 + tokens).windows),
        tokens=tokens,
        chunk_tokens=chunk,
        measured_from_token=start,
        chunks_measured=len(per_run[0]),
        runs=args.repeats,
        ms_per_token_per_chunk=per_run,
        ms_per_token_median=float(np.median(per_run)),
        ms_per_token_min=float(np.min(per_run)),
        ms_per_token_max=float(np.max(per_run)),
        # context: while the output is still inside the first window (caches not yet full)
        ms_per_token_inside_window_median=float(np.median(inside)) if inside else None,
        max_over_min_median=float(np.median(ratios)),
        max_over_min_min=min(ratios),
        max_over_min_max=max(ratios),
        compile_seconds=out.compile_seconds,
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m benchmarks.sampler",
        description=__doc__.split("\n")[0],
    )
    p.add_argument("--configs", default="tiny,small", help="comma-separated: tiny, small (default both)")
    p.add_argument(
        "--lengths", default="1024,4096", help="token counts for cached_vs_full (default 1024,4096)"
    )
    p.add_argument("--batches", default="1,8", help="batch sizes for throughput (default 1,8)")
    p.add_argument(
        "--throughput-tokens", type=int, default=512, help="tokens per throughput run (default 512)"
    )
    p.add_argument("--quick", action="store_true", help="short runs: lengths 256,512, 128 throughput tokens")
    p.add_argument(
        "--sections",
        default="cached_vs_full,throughput,flat",
        help="comma-separated subset of cached_vs_full (with cache_memory), throughput (with "
        "bandwidth_bound), flat (sliding_window_flat); default all",
    )
    p.add_argument(
        "--repeats",
        "--runs",
        dest="repeats",
        type=int,
        default=3,
        help="timed runs per measurement, >= 3, after one untimed run (median, min, max; default 3)",
    )
    p.add_argument("--flat-chunks", type=int, default=4, help="chunks measured past 3 x window (default 4)")
    p.add_argument(
        "--flat-window",
        type=int,
        default=0,
        help="training window of the flat run (default 0 = the config's model.window; --quick: 128)",
    )
    args = p.parse_args(argv)
    sections = set(args.sections.split(","))
    unknown = sections - {"cached_vs_full", "throughput", "flat"}
    if unknown or args.flat_chunks < 2:
        p.error(f"bad --sections {sorted(unknown)} or --flat-chunks < 2")
    require_repeats(p, args.repeats)
    lengths = [256, 512] if args.quick else [int(x) for x in args.lengths.split(",")]
    batches = [int(x) for x in args.batches.split(",")]
    n_tokens = 128 if args.quick else args.throughput_tokens
    bandwidth_stats = copy_bandwidth(repeats=max(5, args.repeats))
    bandwidth = bandwidth_stats.median
    emit(
        name="copy_bandwidth",
        **bandwidth_stats.fields("bytes_per_s"),
        gb_per_s_median=bandwidth / 1e9,
        device=str(jax.devices()[0]),
    )

    for name in args.configs.split(","):
        cfg = load_config(CONFIGS[name]).model
        params = random_params(cfg)
        fns = model_lib.build(cfg)
        sampler = Sampler(cfg)
        num_points = max(cfg.encoder.num_latents, cfg.encoder.max_input_points, 1)
        param_bytes = nbytes(params)

        if "flat" in sections:
            flat_window = args.flat_window or (128 if args.quick else cfg.window)
            sliding_window_flat(name, cfg, params, condition_points(cfg, 1, num_points), flat_window, args)
        if not sections & {"cached_vs_full", "throughput"}:
            continue

        # Memory: the cache past the window (fixed size) for batch 1, default per-depth windows.
        spec = make_cache_spec(cfg, 1, 10 * cfg.window)
        point_spec = jax.ShapeDtypeStruct((1, num_points, 6), jnp.float32)
        shapes = jax.eval_shape(lambda p, x, s=spec, d=sampler.decoder: d.start(p, x, s), params, point_spec)
        emit(
            name="cache_memory",
            config=name,
            batch=1,
            window=cfg.window,
            windows_per_depth=list(spec.windows),
            cache_slots_per_depth=list(spec.lengths),
            kv_cache_bytes=cache_nbytes(shapes, include_cond=False),
            cond_kv_bytes=cache_nbytes(shapes) - cache_nbytes(shapes, include_cond=False),
            param_bytes=param_bytes,
        )

        # Cached vs full-prefix recomputation, batch 1, same process.
        points = condition_points(cfg, 1, num_points)
        if "cached_vs_full" not in sections:
            lengths = []
        cond = jax.jit(fns.encode_points)(params, jnp.asarray(points))
        probe = sorted({max(length // d, 1) for length in lengths for d in (8, 4, 2, 1)})
        full_times = {t: full_forward_seconds(fns, params, cond, t, args.repeats) for t in probe}
        for length in lengths:
            first, outs = timed_generate(sampler, params, points, length, args.repeats)
            cached = stats(out.steps / out.seconds for out in outs)
            full = length / integrated_full_seconds(
                {t: s.median for t, s in full_times.items() if t <= length}, length
            )
            emit(
                name="cached_vs_full",
                config=name,
                tokens=length,
                batch=1,
                repeats=args.repeats,
                **cached.fields("cached_tokens_per_s"),
                full_tokens_per_s=full,
                speedup=cached.median / full,
                full_forward_seconds_at={str(t): s._asdict() for t, s in full_times.items() if t <= length},
                cached_compile_seconds=first.compile_seconds,
            )

        # Throughput and the bandwidth bound.
        for batch in batches if "throughput" in sections else []:
            points_b = condition_points(cfg, batch, num_points)
            _, outs = timed_generate(sampler, params, points_b, n_tokens, args.repeats)
            step = stats(out.seconds / out.steps for out in outs)
            step_s = step.median
            record = dict(
                name="throughput",
                config=name,
                batch=batch,
                tokens=n_tokens,
                repeats=args.repeats,
                **stats(batch * out.steps / out.seconds for out in outs).fields("tokens_per_s"),
                **stats(1e3 * out.seconds / out.steps for out in outs).fields("ms_per_step"),
            )
            emit(**record)
            if batch == 1:
                spec_b = make_cache_spec(cfg, 1, 1 + n_tokens)
                cache = jax.eval_shape(
                    lambda p, x, s=spec_b, d=sampler.decoder: d.start(p, x, s), params, point_spec
                )
                per_token = bytes_read_per_token(cfg, spec_b, cache, params)
                bound = per_token / bandwidth
                emit(
                    name="bandwidth_bound",
                    config=name,
                    batch=1,
                    tokens=n_tokens,
                    bytes_read_per_token=per_token,
                    bound_ms_per_step=1e3 * bound,
                    measured_ms_per_step_median=1e3 * step_s,
                    ratio=step_s / bound,
                )

    return 0


if __name__ == "__main__":
    raise SystemExit(main())
