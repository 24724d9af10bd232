"""Attention kernel benchmark: blockwise vs dense causal self-attention, forward + backward.

    python -m benchmarks.attention [--lengths 2048 4096 9216] [--heads 8] [--head-dim 64]
                                   [--block-q 512] [--block-kv 1024] [--repeats 3] [--dtype float32]

For each length prints one JSON line ``{"name": "attention_fwd_bwd", "seq_len", "dense": {...},
"blockwise": {...}, "time_ratio", "temp_ratio", ...}``: each kernel's jitted gradient of
``sum(attend(q, k, v) · w)`` with respect to q, k and v (batch 1, causal, the decoder's case),
AOT-compiled, with XLA's ``memory_analysis()`` temporaries (``temp_bytes``) and wall time: one
untimed warm-up run each, then ``--repeats`` (≥ 3) runs alternating between the two kernels;
median with min / max. ``time_ratio`` = blockwise / dense median time, ``temp_ratio`` = dense /
blockwise temporaries. The CPU may be shared: times are noisy, the memory figures are not.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.jsonl import emit
from benchmarks.timing import require_repeats, stats, time_interleaved
from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.model.attention import AttentionKernel, attend

KERNELS = ("dense", "blockwise")


def compile_kernel(impl: str, length: int, heads: int, head_dim: int, dtype, block_q: int, block_kv: int):
    """(run() -> None, temp bytes, compile seconds) for one kernel at one length."""
    kernel = AttentionKernel(impl, block_q, block_kv)
    rng = np.random.default_rng(0)
    q, k, v, w = (jnp.asarray(rng.normal(size=(1, length, heads, head_dim)), dtype) for _ in range(4))

    def loss(q, k, v):
        return jnp.sum(attend(q, k, v, causal=True, implementation=kernel).astype(jnp.float32) * w)

    start = time.perf_counter()
    step = jax.jit(jax.grad(loss, argnums=(0, 1, 2))).lower(q, k, v).compile()
    compile_s = time.perf_counter() - start
    temp = step.memory_analysis().temp_size_in_bytes
    return (lambda: jax.block_until_ready(step(q, k, v))), temp, compile_s


def summary(times: list[float]) -> dict:
    median, low, high = stats(times)
    return {"median_s": round(median, 4), "min_s": round(low, 4), "max_s": round(high, 4)}


def bench_length(args, length: int) -> dict:
    dtype = jnp.dtype(args.dtype)
    runs, out = {}, {}
    for impl in KERNELS:
        run, temp, compile_s = compile_kernel(
            impl, length, args.heads, args.head_dim, dtype, args.block_q, args.block_kv
        )
        runs[impl] = run
        out[impl] = {
            "temp_bytes": int(temp),
            "temp_gib": round(temp / 2**30, 4),
            "compile_s": round(compile_s, 2),
        }
    times = time_interleaved(runs, args.repeats)  # warm-up, then interleaved: load hits both alike
    for impl in KERNELS:
        out[impl].update(summary(times[impl]))
    return {
        "name": "attention_fwd_bwd",
        "seq_len": length,
        "batch": 1,
        "heads": args.heads,
        "head_dim": args.head_dim,
        "dtype": args.dtype,
        "causal": True,
        "block_q": args.block_q,
        "block_kv": args.block_kv,
        "backend": jax.default_backend(),
        "repeats": args.repeats,
        **out,
        "time_ratio": round(out["blockwise"]["median_s"] / out["dense"]["median_s"], 3),
        "temp_ratio": round(out["dense"]["temp_bytes"] / max(out["blockwise"]["temp_bytes"], 1), 2),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.attention",
        description=__doc__.split("\n\n")[0],
        formatter_class=DefaultsHelpFormatter,
    )
    parser.add_argument(
        "--lengths",
        type=int,
        nargs="+",
        default=[2048, 4096, 9216],
        help="sequence lengths, one JSON line each",
    )
    parser.add_argument("--heads", type=int, default=8, help="attention heads")
    parser.add_argument("--head-dim", type=int, default=64, help="width of one head")
    parser.add_argument("--block-q", type=int, default=512, help="blockwise kernel: query block length")
    parser.add_argument("--block-kv", type=int, default=1024, help="blockwise kernel: key block length")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per kernel (>= 3), alternating")
    parser.add_argument("--dtype", choices=["float32", "bfloat16"], default="float32", help="q, k, v dtype")
    args = parser.parse_args(argv)
    require_repeats(parser, args.repeats)
    for length in args.lengths:
        emit(bench_length(args, length))
    return 0


if __name__ == "__main__":
    sys.exit(main())
