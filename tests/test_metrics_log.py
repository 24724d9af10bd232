"""metrics.jsonl + TensorBoard (sato_jax.training.metrics_log): flushed per record, one line per step."""

from __future__ import annotations

import json
import math
import os

import numpy as np

from sato_jax.training.metrics_log import MetricsLog, scalars, strict_record, truncate_after


def test_each_record_reaches_disk_before_close(tmp_path):
    log = MetricsLog(str(tmp_path), enabled=True, tensorboard=True)
    log.write({"step": 1, "loss": 2.5})
    (events,) = os.listdir(tmp_path / "tensorboard")
    assert os.path.getsize(tmp_path / "tensorboard" / events) > 0  # a SIGKILL now loses nothing
    assert json.loads((tmp_path / "metrics.jsonl").read_text()) == {"step": 1, "loss": 2.5}
    log.close()


def test_truncate_after_drops_later_steps_and_a_torn_last_line(tmp_path):
    path = tmp_path / "metrics.jsonl"
    rows = [
        {"step": 1, "loss": 3.0},
        {"step": 2, "loss": 2.0},
        {"step": 2, "eval_loss": 2.2},
        {"step": 3, "loss": 1.0},
    ]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows) + '{"step": 4, "lo')
    assert truncate_after(str(path), 2) == 2
    assert [json.loads(line) for line in open(path)] == rows[:3]
    assert truncate_after(str(tmp_path / "missing.jsonl"), 2) == 0


def test_a_resumed_log_continues_after_the_checkpoint_step(tmp_path):
    first = MetricsLog(str(tmp_path), enabled=True, tensorboard=False)
    for step in (1, 2, 3):
        first.write({"step": step, "loss": float(step)})
    first.close()
    second = MetricsLog(str(tmp_path), enabled=True, tensorboard=False, resumed_at=2)
    second.write({"step": 3, "loss": 0.5})
    second.close()
    assert [json.loads(line) for line in open(tmp_path / "metrics.jsonl")] == [
        {"step": 1, "loss": 1.0}, {"step": 2, "loss": 2.0}, {"step": 3, "loss": 0.5},
    ]  # fmt: skip


class _RecordingWriter:
    """Stands in for tensorboardX's SummaryWriter: keeps what ``add_scalar`` was given."""

    def __init__(self):
        self.scalars = []

    def add_scalar(self, key, value, step):
        self.scalars.append((key, value, step))

    def flush(self):
        pass

    def close(self):
        pass


def _strict_loads(line: str):
    def refuse(constant):
        raise ValueError(f"bare {constant} in JSON")

    return json.loads(line, parse_constant=refuse)


def test_a_non_finite_value_is_written_as_null_and_named_and_not_sent_to_tensorboard(tmp_path):
    log = MetricsLog(str(tmp_path), enabled=True, tensorboard=False)
    log._tb = tensorboard = _RecordingWriter()
    log.write({"step": 3, "eval_loss": float("nan")})
    log.write({"step": 4, "loss": np.float32(1.5), "grad_norm": np.float32("inf"), "lr": 1e-3})
    log.close()
    lines = (tmp_path / "metrics.jsonl").read_text().splitlines()
    assert [_strict_loads(line) for line in lines] == [
        {"step": 3, "eval_loss": None, "non_finite": ["eval_loss"]},
        {"step": 4, "loss": 1.5, "grad_norm": None, "lr": 1e-3, "non_finite": ["grad_norm"]},
    ]
    assert tensorboard.scalars == [("loss", 1.5, 4), ("lr", 1e-3, 4)]  # the finite scalars, as before


def test_strict_record_extends_an_existing_non_finite_list_and_leaves_finite_records_alone():
    assert strict_record({"step": 1, "non_finite": ["x"], "y": -math.inf}) == {
        "step": 1, "non_finite": ["x", "y"], "y": None,
    }  # fmt: skip
    assert strict_record({"step": 1, "loss": np.float64(2.0)}) == {"step": 1, "loss": 2.0}


def test_a_group_of_values_becomes_group_slash_key_scalars_and_plain_json():
    record = strict_record(
        {"step": 4, "mfu": np.float32(0.5), "goodput": {"step": np.float64(0.75), "other": 0.25}}
    )
    assert record == {"step": 4, "mfu": 0.5, "goodput": {"step": 0.75, "other": 0.25}}
    assert type(record["goodput"]["step"]) is float  # NumPy scalars become JSON numbers inside groups too
    assert dict(scalars(record)) == {"mfu": 0.5, "goodput/step": 0.75, "goodput/other": 0.25}
