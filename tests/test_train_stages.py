"""The paper's stage chain as shipped: configs/stage1_tri → stage2_uv → stage3_quad, each stage's
``train.init_from`` (relative, as in the configs) resolved against the current directory."""

from __future__ import annotations

import os
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from train_helpers import SMALL_RUN

import sato_jax.model as model_lib
from sato_jax import train
from sato_jax.config import load_config
from sato_jax.training import checkpointing

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# The real stage configs at test size: procedural data (UV islands and quads included), one device.
STAGE_SIZE = SMALL_RUN + [
    "model.heads=2",
    "model.encoder.heads=2",
    "model.encoder.cross_head_groups=2",  # the paper configs' 4 needs 4 heads; keeps the grouped path
    "model.window=32",
    "model.remat=none",
    "model.compute_dtype=float32",
    "data.source=procedural",
    "data.path=''",
    "data.worker_count=0",
    "data.filters.min_faces=1",
    "data.filters.max_faces=100000",
    "data.filters.min_islands=0",
    "data.filters.max_islands=100000",
    "mesh.fsdp=1",
    "mesh.data=-1",
    "train.steps=2",
    "train.grad_accum=1",
    "train.warmup_steps=1",
]


def _train(stage: str, *extra: str) -> int:
    argv = ["--config", os.path.join(ROOT, "configs", f"{stage}.yaml"), "--no-progress", "--no-tensorboard"]
    for item in STAGE_SIZE + list(extra):
        argv += ["--set", item]
    return train.main(argv)


def _last_checkpoint_params(workdir: str, like):
    return checkpointing.load_params(workdir, jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype,
        sharding=jax.sharding.SingleDeviceSharding(jax.devices()[0])), like))  # fmt: skip


@pytest.mark.slow
def test_stage_chain_runs_from_relative_init_from_and_loads_the_previous_stages_params(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)  # the configs' init_from (runs/stage1_tri, runs/stage2_uv) is relative
    loaded = []
    real_load = checkpointing.load_params

    def spy(path, abstract, model_cfg=None):
        params = real_load(path, abstract, model_cfg)
        loaded.append((path, jax.device_get(params)))
        return params

    monkeypatch.setattr(checkpointing, "load_params", spy)
    assert _train("stage1_tri") == 0
    assert not loaded
    for stage, source in (("stage2_uv", "stage1_tri"), ("stage3_quad", "stage2_uv")):
        assert _train(stage) == 0, stage
        path, params = loaded[-1]
        source_dir = tmp_path / "runs" / source / "checkpoints" / "2"
        assert path == str(source_dir)
        out = capsys.readouterr().out
        assert f"initialized params from {source_dir} (train.init_from: runs/{source})" in out
        want = _last_checkpoint_params(str(tmp_path / "runs" / source), params)
        for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(want), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert os.path.isdir(tmp_path / "runs" / "stage3_quad" / "checkpoints" / "2")


def test_init_from_with_other_shapes_is_one_line_naming_the_parameter(tmp_path, monkeypatch, capsys):
    # A stage-I checkpoint of a wider model (zeros: only the shapes matter), then stage II at test size.
    monkeypatch.chdir(tmp_path)
    wide = load_config(os.path.join(ROOT, "configs", "stage1_tri.yaml"), STAGE_SIZE + ["model.width=48"])
    params = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), model_lib.param_shapes(wide.model))
    manager = checkpointing.make_checkpoint_manager("runs/stage1_tri/checkpoints", wide.checkpoint)
    checkpointing.save_checkpoint(manager, 5, {"params": params, "step": jnp.asarray(5)}, None)
    manager.wait_until_finished()
    assert _train("stage2_uv") == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("error: train.init_from: "), err
    assert re.search(
        r"parameter \S+ has shape \(.*48.*\) in the checkpoint but \(.*32.*\) in this model", err
    ), err
