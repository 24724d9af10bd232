"""Checks of ``train.record_example_ids`` output: the per-process data shards of a multi-process run.

The expected shards come from the pipeline's own rule (``split_ids`` then ``example_id_dataset``:
process i visits ``train_ids[i::P]``, shuffled per epoch), not from a copy of it here.
"""

from __future__ import annotations

import json
import os

import numpy as np

from sato_jax.config import load_config
from sato_jax.data.pipeline import example_id_dataset, resolve_batch_size, split_ids
from sato_jax.data.sources import make_source

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def read_example_ids(workdir, process_count: int) -> list[list[list[int]]]:
    """ids[i][s-1]: the source indices process i fed at step s (files must hold steps 1..S in order)."""
    ids = []
    for i in range(process_count):
        path = os.path.join(workdir, "example_ids", f"process_{i}.jsonl")
        records = [json.loads(line) for line in open(path, encoding="utf-8")]
        assert [r["step"] for r in records] == list(range(1, len(records) + 1)), (path, records)
        ids.append([r["ids"] for r in records])
    return ids


def check_example_ids(workdir, config: str, overrides: list[str], process_count: int, steps: int) -> dict:
    """Assert that the P processes fed disjoint shards, each exactly its pipeline shard in the pipeline's
    order, and (when ``steps`` × per-process batch is one epoch of every shard) that together they fed
    every training example exactly once. Returns {"train": ids, "fed": per-process flat lists}."""
    cfg = load_config(os.path.join(ROOT, config), overrides)
    train = [int(i) for i in split_ids(len(make_source(cfg.data)), cfg.data.eval_fraction)["train"]]
    batch = resolve_batch_size(cfg.data.batch_size, cfg.train.batch_size, process_count)
    per_step = read_example_ids(workdir, process_count)
    fed = []
    for i, rows in enumerate(per_step):
        assert len(rows) == steps and all(len(r) == batch for r in rows), (i, rows)
        flat = [x for r in rows for x in r]
        shard = train[i::process_count]
        assert set(flat) <= set(shard), f"process {i} fed {sorted(set(flat) - set(shard))} outside its shard"
        order = example_id_dataset(
            np.asarray(train), split="train", seed=cfg.data.seed, process_index=i, process_count=process_count
        )
        expected = [int(order[k]) for k in range(len(flat))]
        assert flat == expected, f"process {i} fed {flat}, its pipeline shard gives {expected}"
        fed.append(flat)
    for i in range(process_count):
        for j in range(i + 1, process_count):
            assert not set(fed[i]) & set(fed[j]), (
                f"processes {i} and {j} both fed {set(fed[i]) & set(fed[j])}"
            )
    if all(len(fed[i]) == len(train[i::process_count]) for i in range(process_count)):  # one epoch
        union = sorted(x for f in fed for x in f)
        assert union == sorted(train), f"one epoch fed {union}, the training split is {sorted(train)}"
    return {"train": train, "fed": fed}
