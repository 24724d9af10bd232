"""Sequence packing: row fill, meshes per batch and training throughput, packed against unpacked.

    python -m benchmarks.packing [--config configs/generalize.yaml] [--slots 2 3 4] [--batches 30] [--repeats 5]

For the unpacked pipeline and each ``data.pack_slots`` value, on the config's own data and model:

* ``{"name": "packing_fill", "pack_slots", "batches", "fill", "meshes_per_batch"}`` — over the
  first ``--batches`` training batches of the real pipeline (``make_dataset``): the share of row
  positions that are counted targets, and the meshes per batch (``pack_slots`` null = unpacked);
* ``{"name": "packing_step", "pack_slots", "step_s_median/min/max", "target_tokens_per_s",
  "meshes_per_s", "speedup_vs_unpacked"}`` — the trainer's own train step (optimizer included) on
  real batches of each pipeline, jitted once per variant, one untimed step each, then ``--repeats``
  (≥ 3) rounds timing one step of every variant in turn (interleaved, so load changes hit all
  alike). Throughputs use the median step time and the timed batches' mean target tokens / meshes;
  the speedup is the ratio of target tokens per second to the unpacked step's, in the same run.
"""

from __future__ import annotations

import argparse
import math
import sys

import jax
import numpy as np

from benchmarks.jsonl import emit
from benchmarks.timing import require_repeats, stats, time_interleaved
from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.config import load_config
from sato_jax.data.pipeline import make_dataset


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.packing",
        description="Row fill and train-step throughput of sequence packing (data.pack) against unpacked rows.",
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("--config", default="configs/generalize.yaml", help="training config (its data and model)")
    p.add_argument(
        "--slots", type=int, nargs="+", default=[2, 3, 4], help="data.pack_slots values to compare"
    )
    p.add_argument("--batches", type=int, default=30, help="training batches read for the fill figures")
    p.add_argument("--repeats", type=int, default=5, help="timed train steps per variant (>= 3)")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="config override (repeatable)"
    )
    return p


def _variant_config(args, slots: int | None):
    pack = [] if slots is None else ["data.pack=true", f"data.pack_slots={slots}"]
    return load_config(args.config, [*args.set, "data.pack=false", *pack])


def _read_batches(cfg, count: int) -> list[dict]:
    with make_dataset(
        cfg.data,
        split="train",
        global_batch_size=cfg.train.batch_size,
        pack_align=math.prod(cfg.model.shortening),  # as the trainer packs them
        process_index=0,
        process_count=1,
    ) as it:
        return [next(it) for _ in range(count)]


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    require_repeats(parser, args.repeats)
    if args.batches < args.repeats + 1:
        parser.error(f"--batches must be >= --repeats + 1 ({args.repeats + 1}), got {args.batches}")
    if any(s < 1 for s in args.slots):
        parser.error(f"--slots must be >= 1, got {args.slots}")
    from sato_jax import model as model_lib
    from sato_jax.training.optimizer import make_lr_schedule, make_optimizer
    from sato_jax.training.train_step import make_init_state, make_train_step

    variants = [None, *args.slots]
    steps, batches, feeds = {}, {}, {}
    for slots in variants:
        cfg = _variant_config(args, slots)
        batches[slots] = _read_batches(cfg, args.batches)
        real = [b["example_id"] >= 0 for b in batches[slots]]
        emit(
            name="packing_fill",
            pack_slots=slots,
            batches=args.batches,
            fill=round(float(np.mean([b["loss_mask"].mean() for b in batches[slots]])), 4),
            meshes_per_batch=round(float(np.mean([r.sum() for r in real])), 2),
            rows=int(batches[slots][0]["inputs"].shape[0]),
            window=int(batches[slots][0]["inputs"].shape[1]),
        )
        init, apply = model_lib.create(cfg.model)
        optimizer = make_optimizer(cfg.train)
        state = make_init_state(init, optimizer, cfg.data.window, cfg.data.num_points)(
            jax.random.PRNGKey(cfg.train.seed)
        )
        step = jax.jit(make_train_step(apply, optimizer, make_lr_schedule(cfg.train)))
        steps[slots] = [step, state, 0]

    def run(slots):
        def one_step():
            step, state, n = steps[slots]
            batch = batches[slots][n % len(batches[slots])]
            state, metrics = step(state, batch)
            jax.block_until_ready(metrics["loss"])
            steps[slots] = [step, state, n + 1]
            feeds.setdefault(slots, []).append(batch)

        return one_step

    times = time_interleaved({slots: run(slots) for slots in variants}, args.repeats)
    rates = {}
    for slots in variants:
        timed = feeds[slots][1:]  # the first feed was the untimed warm-up step
        step_stats = stats(times[slots])
        target_tokens = float(np.mean([b["loss_mask"].sum() for b in timed]))
        meshes = float(np.mean([(b["example_id"] >= 0).sum() for b in timed]))
        rates[slots] = target_tokens / step_stats.median
        emit(
            name="packing_step",
            pack_slots=slots,
            repeats=args.repeats,
            **step_stats.fields("step_s", 3),
            target_tokens_per_step=round(target_tokens, 1),
            target_tokens_per_s=round(rates[slots], 1),
            meshes_per_s=round(meshes / step_stats.median, 2),
            speedup_vs_unpacked=round(rates[slots] / rates[None], 3),
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
