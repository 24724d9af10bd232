"""Model benchmark: hourglass vs flat transformer training throughput, and paper-scale memory.

    python -m benchmarks.model [--width 64] [--heads 1] [--lengths 1024 4096 9216] [--skip-memory]

Prints one JSON object per line:

* ``{"name": "hourglass_vs_flat", "seq_len", "hourglass_tokens_per_s", "flat_tokens_per_s",
  "speedup", ...}`` for each sequence length: forward+backward (jitted ``value_and_grad`` of
  the token cross-entropy) of the hourglass ``levels`` / ``shortening`` against a flat
  transformer with the same total number of blocks and the same width, measured side by
  side in the same process (one untimed warm-up run each, then ``--repeats`` ≥ 3 alternating timed
  runs of the AOT-compiled step: median with min/max);
* ``{"name": "paper_train_step_memory", ...}``: XLA's ``compiled.memory_analysis()`` of the
  paper-scale (configs/sato_0p5b.yaml) AdamW train step at batch 1, window 9216, 81,920
  points — lowered from ShapeDtypeStructs and compiled only, never run.

The CPU is shared: figures on a loaded machine are lower bounds and noisy.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

import sato_jax.model as model_lib
from benchmarks.jsonl import emit
from benchmarks.timing import require_repeats, stats, time_interleaved
from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.config import load_config
from sato_jax.model.testing import quick_params
from sato_jax.tokenizer import vocab


def token_loss(apply, params, tokens, points):
    """Mean next-token cross-entropy of tokens [B, L+1] (inputs [:, :-1], targets [:, 1:])."""
    logits = apply(params, tokens[:, :-1], points)
    logp = jax.nn.log_softmax(logits, axis=-1)
    return -jnp.mean(jnp.take_along_axis(logp, tokens[:, 1:, None], axis=-1))


def compile_train_step(cfg, batch: int, length: int, num_points: int):
    """AOT-compile one jitted forward+backward; returns (run() -> None, compile seconds)."""
    _, apply = model_lib.create(cfg)
    params = quick_params(cfg)
    rng = np.random.default_rng(0)
    tokens = jnp.asarray(rng.integers(0, vocab.VOCAB_SIZE, (batch, length + 1)), jnp.int32)
    points = jnp.asarray(rng.normal(size=(batch, num_points, 6)) * 0.3, jnp.float32)
    start = time.perf_counter()
    step = (
        jax.jit(jax.value_and_grad(lambda p, t, x: token_loss(apply, p, t, x)))
        .lower(params, tokens, points)
        .compile()
    )
    compile_s = time.perf_counter() - start
    return lambda: jax.block_until_ready(step(params, tokens, points)), compile_s


def time_side_by_side(runs: dict, repeats: int) -> dict:
    """One untimed warm-up run each, then alternate (a, b, a, b, ...) so load changes on a shared CPU
    hit both; ``{name: Stats(median, min, max) seconds}``."""
    return {name: stats(ts) for name, ts in time_interleaved(runs, repeats).items()}


def hourglass_vs_flat(args) -> list[dict]:
    common = [
        f"model.width={args.width}",
        f"model.heads={args.heads}",
        f"model.remat={'full' if args.remat else 'none'}",
        f"model.encoder.width={args.width}",
        f"model.encoder.heads={args.heads}",
        f"model.encoder.num_latents={args.num_latents}",
        "model.encoder.num_layers=0",
        "model.encoder.query_sampling=random",
    ]
    hourglass = load_config(
        None, common + [f"model.levels={args.levels}", f"model.shortening={args.shortening}"]
    ).model
    flat = load_config(None, common + [f"model.levels=[{sum(args.levels)}]", "model.shortening=[]"]).model
    rows = []
    for length in tqdm(
        args.lengths, desc="hourglass vs flat", file=sys.stderr, disable=not sys.stderr.isatty()
    ):
        run_h, compile_h = compile_train_step(hourglass, args.batch, length, args.num_latents)
        run_f, compile_f = compile_train_step(flat, args.batch, length, args.num_latents)
        seconds = time_side_by_side({"hourglass": run_h, "flat": run_f}, args.repeats)
        h = {"seconds": seconds["hourglass"][0], "compile_s": compile_h}
        f = {"seconds": seconds["flat"][0], "compile_s": compile_f}
        tokens = args.batch * length
        row = {
            "name": "hourglass_vs_flat",
            "seq_len": length,
            "hourglass_tokens_per_s": round(tokens / h["seconds"], 1),
            "flat_tokens_per_s": round(tokens / f["seconds"], 1),
            "speedup": round(f["seconds"] / h["seconds"], 3),
            "hourglass_step_s": round(h["seconds"], 4),
            "hourglass_step_min_s": round(seconds["hourglass"][1], 4),
            "hourglass_step_max_s": round(seconds["hourglass"][2], 4),
            "flat_step_s": round(f["seconds"], 4),
            "flat_step_min_s": round(seconds["flat"][1], 4),
            "flat_step_max_s": round(seconds["flat"][2], 4),
            "hourglass_compile_s": round(h["compile_s"], 2),
            "flat_compile_s": round(f["compile_s"], 2),
            "levels": args.levels,
            "shortening": args.shortening,
            "flat_levels": [sum(args.levels)],
            "width": args.width,
            "heads": args.heads,
            "batch": args.batch,
            "num_latents": args.num_latents,
            "remat": args.remat,
            "repeats": args.repeats,
            "warmup_run": True,
            "device": jax.devices()[0].device_kind,
        }
        emit(row)
        rows.append(row)
    return rows


def paper_train_step_memory(config_path: str, window: int, num_points: int) -> dict:
    """Compile (never run) the AdamW train step of the paper config at batch 1."""
    import optax

    cfg = load_config(config_path).model
    _, apply = model_lib.create(cfg)
    optimizer = optax.adamw(1e-4, weight_decay=0.1)
    params = model_lib.param_shapes(cfg)
    opt_state = jax.eval_shape(optimizer.init, params)
    tokens = jax.ShapeDtypeStruct((1, window + 1), jnp.int32)
    points = jax.ShapeDtypeStruct((1, num_points, 6), jnp.float32)

    def train_step(params, opt_state, tokens, points):
        loss, grads = jax.value_and_grad(lambda p: token_loss(apply, p, tokens, points))(params)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    start = time.perf_counter()
    lowered = jax.jit(train_step, donate_argnums=(0, 1)).lower(params, opt_state, tokens, points)
    compiled = lowered.compile()
    compile_s = time.perf_counter() - start
    mem = compiled.memory_analysis()
    fields = [
        "argument_size_in_bytes",
        "output_size_in_bytes",
        "alias_size_in_bytes",
        "temp_size_in_bytes",
        "generated_code_size_in_bytes",
    ]
    out = {"name": "paper_train_step_memory", "config": config_path, "batch": 1, "window": window}
    out["num_points"] = num_points
    for field in fields:
        value = getattr(mem, field, None)
        if value is not None:
            out[field] = int(value)
            out[field.replace("_in_bytes", "_gib")] = round(int(value) / 2**30, 3)
    if all(f in out for f in fields[:4]):
        peak = out["argument_size_in_bytes"] + out["output_size_in_bytes"]
        peak += out["temp_size_in_bytes"] - out["alias_size_in_bytes"]
        out["peak_estimate_gib"] = round(peak / 2**30, 3)
    summary = model_lib.param_shapes(cfg)
    out["params"] = int(sum(np.prod(x.shape) for x in jax.tree.leaves(summary)))
    out["compute_dtype"], out["remat"] = cfg.compute_dtype, cfg.remat
    out["compile_s"] = round(compile_s, 1)
    out["device"] = jax.devices()[0].device_kind
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m benchmarks.model",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument("--width", type=int, default=32, help="model width of both models (reduced for CPU)")
    parser.add_argument("--heads", type=int, default=1, help="attention heads of both models")
    parser.add_argument("--batch", type=int, default=1, help="sequences per step")
    parser.add_argument(
        "--lengths", type=int, nargs="+", default=[1024, 4096, 9216], help="sequence lengths to measure"
    )
    parser.add_argument(
        "--levels", type=int, nargs="+", default=[4, 4, 5, 4, 4], help="hourglass blocks per level"
    )
    parser.add_argument(
        "--shortening", type=int, nargs="+", default=[3, 3], help="hourglass shortening factors"
    )
    parser.add_argument("--num-latents", type=int, default=16, help="condition tokens (encoder queries)")
    parser.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="timed runs per model and length, >= 3, after one untimed warm-up run (median, min, max)",
    )
    parser.add_argument(
        "--no-remat",
        dest="remat",
        action="store_false",
        help="keep activations instead of rematerialising each block (more memory)",
    )
    parser.add_argument("--skip-speed", action="store_true", help="skip the hourglass-vs-flat timing")
    parser.add_argument("--skip-memory", action="store_true", help="skip the paper-scale memory analysis")
    parser.add_argument(
        "--config", default="configs/sato_0p5b.yaml", help="paper-scale config for the memory"
    )
    parser.add_argument("--window", type=int, default=9216, help="train window of the memory analysis")
    parser.add_argument(
        "--num-points", type=int, default=81920, help="condition points of the memory analysis"
    )
    args = parser.parse_args(argv)
    require_repeats(parser, args.repeats)
    if not args.skip_speed:
        hourglass_vs_flat(args)
    if not args.skip_memory:
        emit(paper_train_step_memory(args.config, args.window, args.num_points))
    return 0


if __name__ == "__main__":
    sys.exit(main())
