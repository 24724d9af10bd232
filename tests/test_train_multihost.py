"""``launch/local_multihost.sh 2``: two processes over loopback (gloo) train the tiny config in lock-step,
each on its own shard of the data: over one epoch the two shards cover the training split exactly once."""

from __future__ import annotations

import json
import os
import re
import subprocess

import pytest
from example_ids_check import check_example_ids
from train_helpers import SMALL_MODEL

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LOSS_LINE = re.compile(r"step (\d+)/3 loss ([0-9.]+)")


# 16 meshes, a quarter held out: 12 training meshes (none rejected by the tiny filters), 6 per process;
# a global batch of 4 is 2 per process, so 3 steps are exactly one epoch.
EPOCH_DATA = ["data.procedural.num_meshes=16", "data.eval_fraction=0.25", "train.batch_size=4"]


@pytest.mark.slow
def test_two_local_processes_run_three_tiny_steps_on_disjoint_shards_covering_one_epoch(tmp_path):
    log_dir = tmp_path / "logs"
    env = {
        **os.environ,
        "LOG_DIR": str(log_dir),
        "PYTHONPATH": os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]),
    }
    cmd = [
        os.path.join(ROOT, "launch", "local_multihost.sh"), "2",
        "--config", "configs/tiny.yaml", "--workdir", str(tmp_path / "run"), "--no-tensorboard",
        "--set", "train.steps=3", "--set", "train.log_every=1",
        "--set", "data.window=128", "--set", "data.num_points=256", "--set", "train.eval_every=0",
        "--set", "train.record_example_ids=true",
    ]  # fmt: skip
    for item in EPOCH_DATA + SMALL_MODEL:  # the smallest real model: the launch is under test
        cmd += ["--set", item]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    losses = []
    for i in range(2):
        text = (log_dir / f"process_{i}.log").read_text()
        found = [(int(s), float(v)) for s, v in LOSS_LINE.findall(text)]
        assert [s for s, _ in found] == [1, 2, 3], text[-2000:]
        losses.append(found)
        assert "done: step 3/3" in text
    assert losses[0] == losses[1]
    # Only process 0 writes the metrics file: one record per step, no duplicates.
    records = [json.loads(line) for line in open(tmp_path / "run" / "metrics.jsonl")]
    assert [r["step"] for r in records] == [1, 2, 3]
    assert [round(r["loss"], 6) for r in records] == [v for _, v in losses[0]]
    assert (tmp_path / "run" / "checkpoints" / "3").is_dir()
    # Each process fed its own pipeline shard; the two are disjoint and make up the training split.
    fed = check_example_ids(tmp_path / "run", "configs/tiny.yaml", EPOCH_DATA, process_count=2, steps=3)
    assert len(fed["train"]) == 12 and [len(f) for f in fed["fed"]] == [6, 6]
    for i in range(2):
        assert f"process {i} of 2" in (log_dir / f"process_{i}.log").read_text()


def test_launcher_rejects_a_missing_process_count():
    proc = subprocess.run(
        [os.path.join(ROOT, "launch", "local_multihost.sh")], capture_output=True, text=True
    )
    assert proc.returncode == 2 and "usage" in proc.stderr


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(mode="off", coordinator_address="127.0.0.1:1234"), "--distributed off runs one process: drop --coordinator-address"),
        (dict(mode="auto", coordinator_address="127.0.0.1:1234", num_processes=2), "missing: --process-id"),
        (dict(mode="auto", coordinator_address="127.0.0.1:1234", num_processes=0, process_id=0), "--num-processes must be >= 1, got 0"),
        (dict(mode="on", coordinator_address="127.0.0.1:1234", num_processes=2, process_id=2), r"--process-id must be in \[0, 2\), got 2"),
    ],
)  # fmt: skip
def test_launch_flags_that_contradict_or_are_out_of_range_are_refused_before_jax_starts(kwargs, message):
    from sato_jax.training.distributed import initialize_distributed

    with pytest.raises(ValueError, match=message):
        initialize_distributed(**kwargs)
