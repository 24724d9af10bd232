"""``python -m sato_jax.plan``: the per-device memory plan of the real sharded train step."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from conftest import is_fast_compile_flag
from train_helpers import SMALL_RUN

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _plan(*args: str, tmpdir=None) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")])}
    if tmpdir is not None:
        env["TMPDIR"] = str(tmpdir)  # where the plan's dump folder goes (tempfile.mkdtemp)
    # The test run's XLA:CPU compile settings (conftest.py) carry over, nothing else: the plan adds
    # its own device count and dump flags (the compile it measures is cheaper; what the tests check
    # is not the optimised build's bytes).
    env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split() if is_fast_compile_flag(f))
    return subprocess.run([sys.executable, "-m", "sato_jax.plan", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)  # fmt: skip


def test_plan_compiles_the_sharded_step_without_touching_data_or_init_from_and_removes_its_dump(tmp_path):
    overrides = SMALL_RUN + ["mesh.fsdp=2", "mesh.data=1", "data.source=directory", "data.path=/nonexistent",
                             "train.init_from=/nonexistent/run"]  # fmt: skip
    proc = _plan(
        "--config", "configs/tiny.yaml", "--devices", "2", "--json", *[f"--set={o}" for o in overrides],
        tmpdir=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert list(tmp_path.iterdir()) == []  # the buffer-assignment dump was read, then removed
    (line,) = proc.stdout.strip().splitlines()  # --json: ONE line
    plan = json.loads(line)
    assert plan["devices"] == 2 and plan["mesh"] == {"data": 1, "fsdp": 2, "tensor": 1}
    assert plan["peak_sum_gib_per_device"] > plan["temp_gib_per_device"] > 0
    # XLA:CPU's own peak figure counts the arguments only (below the temporaries): the sum stands.
    assert plan["peak_source"] == "sum" and plan["peak_gib_per_device"] == plan["peak_sum_gib_per_device"]
    assert plan["params_leaves_sharded"] > 0  # fsdp=2 splits the embed axis of the weights
    temporaries = plan["largest_temporaries"]
    assert temporaries and all(t["bytes"] > 0 and t["shape"] and t["instruction"] for t in temporaries)
    assert temporaries == sorted(temporaries, key=lambda t: -t["bytes"])
    assert any("jit(train_step)" in t["op"] for t in temporaries)
    assert plan["compile_s_includes_dump"] is True


def test_plan_compiles_the_packed_step_sharded_over_two_devices_and_top_0_dumps_nothing(tmp_path):
    overrides = SMALL_RUN + ["mesh.data=2", "mesh.fsdp=1", "data.pack=true", "data.pack_slots=3"]
    proc = _plan(
        "--config", "configs/tiny.yaml", "--devices", "2", "--json", "--top", "0",
        *[f"--set={o}" for o in overrides], tmpdir=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    plan = json.loads(proc.stdout.strip().splitlines()[-1])
    assert plan["pack_slots"] == 3 and plan["mesh"] == {"data": 2, "fsdp": 1, "tensor": 1}
    assert plan["peak_gib_per_device"] > 0
    # --top 0: the compile alone (no HLO dump inside compile_s), and the plan says so
    assert plan["largest_temporaries"] is None and plan["compile_s_includes_dump"] is False
    assert "--top 0" in plan["largest_temporaries_reason"] and list(tmp_path.iterdir()) == []


def test_plan_table_and_errors():
    proc = _plan("--config", "configs/tiny.yaml", *[f"--set={o}" for o in SMALL_RUN], "--top", "3")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "per device: arguments" in proc.stdout and "largest temporary buffers" in proc.stdout
    bad = _plan("--config", "configs/tiny.yaml", "--devices", "3", "--set", "mesh.fsdp=2")
    assert bad.returncode == 2 and bad.stderr.strip().startswith("error: ") and "Traceback" not in bad.stderr
    negative = _plan("--config", "configs/tiny.yaml", "--top", "-1")
    assert negative.returncode == 2 and "--top must be >= 0" in negative.stderr


def test_flags_a_program_does_not_read_are_refused_not_ignored():
    train = _plan("--config", "configs/tiny.yaml", "--batch", "99", "--prompt-len", "7")
    assert train.returncode == 2 and "Traceback" not in train.stderr
    assert "--batch, --prompt-len: not read by --program train" in train.stderr
    assert "--set train.batch_size=N" in train.stderr
    decode = _plan("--config", "configs/tiny.yaml", "--program", "decode", "--prompt-len", "7")
    assert decode.returncode == 2 and "--prompt-len: not read by --program decode" in decode.stderr
