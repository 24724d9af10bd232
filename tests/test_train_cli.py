"""``python -m sato_jax.train``: flags, clear config errors, and preemption (SIGTERM / SIGKILL) + ``--resume``."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest
from train_helpers import SMALL_RUN, truncate_checkpoint_arrays

from sato_jax import train

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_help_explains_every_flag():
    text = train.build_parser().format_help()
    for flag in (
        "--config",
        "--set",
        "--workdir",
        "--resume",
        "--no-progress",
        "--no-tensorboard",
        "--distributed",
        "--coordinator-address",
        "--num-processes",
        "--process-id",
    ):
        assert flag in text
    assert "SATO_COORDINATOR_ADDRESS" in text


@pytest.mark.parametrize(
    "yaml_text, overrides, message",
    [
        ("train:\n  stepz: 3\n", [], "unknown config key 'train.stepz'"),
        ("train:\n  steps: three\n", [], "train.steps: expected an integer"),
        ("", ["mesh.data=-1", "mesh.fsdp=-1"], "at most one mesh axis may be -1"),
        ("", ["train.batch_size=3", "train.grad_accum=2"], "not divisible by train.grad_accum=2"),
        ("", ["mesh.data=3"], "mesh: data*fsdp*tensor = 3 but there are 1 devices"),
        ("model: [1, 2]\n", [], "expected a mapping for section ModelConfig"),
        ("train: {steps: 2\n", [], "not valid YAML"),
        ("", ["model.width=0"], "model.width and model.heads must be >= 1, got 0 and"),
        ("", ["model.heads=0"], "model.width and model.heads must be >= 1"),
        ("", ["model.encoder.width=-8"], "encoder.width and encoder.heads must be >= 1, got -8"),
        ("", ["model.rope_theta=0"], "model.rope_theta must be > 0, got 0"),
    ],
)
def test_bad_config_gives_one_clear_error(tmp_path, capsys, yaml_text, overrides, message):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml_text)
    args = ["--config", str(path), "--workdir", str(tmp_path / "run"), "--no-tensorboard"]
    for item in overrides:
        args += ["--set", item]
    assert train.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and err.count("error: ") == 1 and message in err, err
    assert "Traceback" not in err
    assert not (tmp_path / "run" / "metrics.jsonl").exists()


def test_a_bad_cpu_peak_in_the_environment_is_one_error_line_before_the_workdir(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.setenv("SATO_CPU_PEAK_FLOPS", "fast")
    args = ["--config", "configs/tiny.yaml", "--workdir", str(tmp_path / "run"), "--no-tensorboard"]
    assert train.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: SATO_CPU_PEAK_FLOPS='fast': expected a positive number of FLOP/s, e.g. 2e11", err
    assert not (tmp_path / "run").exists()


def test_missing_config_file_is_named(tmp_path, capsys):
    assert train.main(["--config", str(tmp_path / "nope.yaml")]) == 2
    assert "config file not found" in capsys.readouterr().err


def _train_cmd(workdir, *extra):
    """The loop tests' small run (same compiled programs), 13 steps, checkpoints every 2."""
    overrides = SMALL_RUN + ["train.steps=13", "checkpoint.every=2", "checkpoint.keep=3"]
    return [
        sys.executable, "-m", "sato_jax.train", "--config", "configs/tiny.yaml", "--workdir", str(workdir),
        "--no-tensorboard", "--no-progress", *[f"--set={item}" for item in overrides], *extra,
    ]  # fmt: skip


def _losses(workdir) -> list[tuple[int, float]]:
    path = os.path.join(workdir, "metrics.jsonl")
    if not os.path.exists(path):
        return []
    rows = []
    for line in open(path):
        if line.endswith("\n"):
            record = json.loads(line)
            if "loss" in record:
                rows.append((record["step"], record["loss"]))
    return rows


def _wait_for_step(proc, workdir, step, timeout=300):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(s >= step for s, _ in _losses(workdir)):
            return
        if proc.poll() is not None:
            raise AssertionError(f"training exited early ({proc.returncode}): {proc.stdout.read()}")
        time.sleep(0.05)
    raise AssertionError(f"step {step} not reached in {timeout} s")


@pytest.mark.slow
def test_sigterm_sigkill_and_a_truncated_checkpoint_then_resume_reproduce_the_uninterrupted_losses(tmp_path):
    env = {
        **os.environ,
        "JAX_PLATFORMS": "cpu",
        "PYTHONPATH": os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]),
    }
    run = dict(cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    full_dir, cut_dir = tmp_path / "full", tmp_path / "cut"
    full = subprocess.Popen(_train_cmd(full_dir), **run)
    # The interrupted run keeps its compiled programs in its workdir (train.compilation_cache, the
    # default; not the test session's shared JAX_COMPILATION_CACHE_DIR): each restart loads them.
    workdir_cache_env = {k: v for k, v in env.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    run = {**run, "env": workdir_cache_env}

    # 1) SIGTERM (preemption): saves at the end of the current step and exits 0.
    cut = subprocess.Popen(_train_cmd(cut_dir), **run)
    _wait_for_step(cut, cut_dir, 3)
    cut.send_signal(signal.SIGTERM)
    out, _ = cut.communicate(timeout=300)
    assert cut.returncode == 0, out
    stopped_at = int(re.search(r"stopped by SIGTERM after step (\d+); checkpoint saved", out).group(1))

    # 2) --resume, then SIGKILL mid-run: no chance to save; an async save may be half written.
    resumed = subprocess.Popen(_train_cmd(cut_dir, "--resume"), **run)
    _wait_for_step(resumed, cut_dir, stopped_at + 4)
    resumed.send_signal(signal.SIGKILL)
    out, _ = resumed.communicate(timeout=60)
    assert f"resumed from {cut_dir / 'checkpoints'} at step {stopped_at}" in out
    complete = sorted(int(d) for d in os.listdir(cut_dir / "checkpoints") if d.isdigit())
    assert complete[-1] >= stopped_at and len(complete) >= 2

    # 3) The newest complete checkpoint's array data cut short (a disk error, a truncated copy), then
    # --resume again: that step is one warning line — none of Orbax's leftovers of the failed read
    # (closed-loop callbacks, unretrieved read errors: ~1,400 lines before) — and the run continues
    # from the newest one that restores (each one skipped is said) and finishes.
    truncate_checkpoint_arrays(cut_dir / "checkpoints" / str(complete[-1]) / "state")
    logged = {**run, "env": {**workdir_cache_env, "JAX_LOG_COMPILES": "1"}}  # JAX then logs cache hits
    final = subprocess.run(_train_cmd(cut_dir, "--resume"), timeout=300, **logged)
    assert final.returncode == 0, final.stdout
    assert f"compilation cache: {cut_dir / 'compilation_cache'}" in final.stdout
    assert "Persistent compilation cache hit for 'jit_train_step'" in final.stdout, final.stdout[-3000:]
    resumed_at = int(re.search(r"resumed from .* at step (\d+)", final.stdout).group(1))
    skipped = [
        int(s)
        for s in re.findall(r"warning: skipping checkpoint step (\d+) \(it does not restore:", final.stdout)
    ]
    assert skipped[:1] == [complete[-1]] and resumed_at in complete[:-1], final.stdout[-3000:]
    assert skipped == [s for s in reversed(complete) if s > resumed_at], final.stdout[-3000:]
    for leftover in ("Event loop is closed", "never retrieved", "Traceback"):
        assert leftover not in final.stdout, final.stdout[-3000:]

    out, _ = full.communicate(timeout=300)
    assert full.returncode == 0, out
    reference = dict(_losses(full_dir))
    assert sorted(reference) == list(range(1, 14))
    cut_rows = _losses(cut_dir)
    assert {s for s, _ in cut_rows} == set(range(1, 14))
    for step, loss in cut_rows:  # every step, including those run twice, bit-identical
        assert loss == reference[step], (step, loss, reference[step])


def test_locked_workdir_is_one_line_and_exit_2(tmp_path, capsys):
    import socket

    (tmp_path / "train.lock").write_text(json.dumps({"host": socket.gethostname(), "pid": os.getpid()}))
    args = ["--config", "configs/tiny.yaml", "--workdir", str(tmp_path), "--no-tensorboard", "--no-progress"]
    assert train.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "is in use by another training run" in err, err
    assert sorted(os.listdir(tmp_path)) == ["train.lock"]  # nothing else written


def _data_case(tmp_path, kind):
    if kind == "missing directory":
        return [
            "data.source=directory",
            f"data.path={tmp_path / 'nowhere'}",
        ], "no such mesh file or directory"
    if kind == "missing shards":
        return ["data.source=arrayrecord", f"data.path={tmp_path / 'nowhere'}"], "no such ArrayRecord"
    if kind == "folder without meshes":
        (tmp_path / "empty").mkdir()
        return ["data.source=directory", f"data.path={tmp_path / 'empty'}"], "no mesh files"
    if kind == "a shard folder as a directory source":
        (tmp_path / "shards").mkdir()
        (tmp_path / "shards" / "shard-00000-of-00001.array_record").write_bytes(b"")
        return ["data.source=directory", f"data.path={tmp_path / 'shards'}"], "use data.source=arrayrecord"
    if kind == "every mesh rejected":
        (tmp_path / "bad").mkdir()
        for i in range(3):
            (tmp_path / "bad" / f"bad{i}.obj").write_text("v 0 0 0\nf 1 2\n")
        return ["data.source=directory", f"data.path={tmp_path / 'bad'}", "data.eval_fraction=0"], "rejected"
    assert kind == "empty eval split"
    return ["data.eval_fraction=0", "train.eval_every=2"], "the eval split is empty"


@pytest.mark.parametrize(
    "kind",
    [
        "missing directory",
        "missing shards",
        "folder without meshes",
        "a shard folder as a directory source",
        "every mesh rejected",
        "empty eval split",
    ],
)
def test_data_that_cannot_feed_training_is_one_error_line_exit_2_and_no_workdir(tmp_path, capsys, kind):
    overrides, message = _data_case(tmp_path, kind)
    args = ["--config", "configs/tiny.yaml", "--workdir", str(tmp_path / "run"), "--no-tensorboard"]
    for item in SMALL_RUN + overrides:
        args += ["--set", item]
    assert train.main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: data") and message in err[-1], err
    assert not any("Traceback" in line for line in err)
    assert not (tmp_path / "run").exists()  # no config.yaml, checkpoints/, tensorboard/ or train.lock


def test_a_bad_init_from_is_one_error_line_and_the_new_workdir_is_not_made(tmp_path, capsys):
    """A missing train.init_from, or one holding another model's params (read from its metadata),
    is said before the fresh run makes its workdir (no checkpoints/, cache or metrics left)."""
    import jax.numpy as jnp
    from tiny_model import random_params

    from sato_jax.config import load_config
    from sato_jax.training import checkpointing

    other = load_config("configs/tiny.yaml", SMALL_RUN + ["model.width=64"])  # SMALL_RUN's is 32
    manager = checkpointing.make_checkpoint_manager(str(tmp_path / "src" / "checkpoints"), other.checkpoint)
    params = random_params(other.model)
    checkpointing.save_checkpoint(manager, 3, {"params": params, "step": jnp.asarray(3)}, None)
    manager.wait_until_finished()
    for source, message in (
        (tmp_path / "nowhere", "does not exist"),
        (
            tmp_path / "src",
            "parameter ['decoder']['embed'] has shape (4864, 64) in the checkpoint but (4864, 32)",
        ),
    ):
        args = ["--config", "configs/tiny.yaml", "--workdir", str(tmp_path / "run"), "--no-tensorboard"]
        for item in SMALL_RUN + [f"train.init_from={source}"]:
            args += ["--set", item]
        assert train.main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith("error: train.init_from: ") and message in err[-1], err
        assert not (tmp_path / "run").exists()
