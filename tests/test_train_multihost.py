"""``launch/local_multihost.sh 2``: two processes over loopback (gloo) train the tiny config in lock-step."""

from __future__ import annotations

import json
import os
import re
import subprocess

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LOSS_LINE = re.compile(r"step (\d+)/3 loss ([0-9.]+)")


@pytest.mark.slow
def test_two_local_processes_run_three_tiny_steps_with_identical_losses(tmp_path):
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
    ]  # fmt: skip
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


def test_launcher_rejects_a_missing_process_count():
    proc = subprocess.run(
        [os.path.join(ROOT, "launch", "local_multihost.sh")], capture_output=True, text=True
    )
    assert proc.returncode == 2 and "usage" in proc.stderr
