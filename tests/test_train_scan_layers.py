"""model.scan_layers across runs: a run resumes, and a stage starts (train.init_from), from
checkpoints of the other parameter layout; inference loads a stacked run's params unrolled."""

from __future__ import annotations

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest
from train_helpers import SMALL_RUN

from sato_jax.config import load_config
from sato_jax.model import layer_stacking, param_shapes
from sato_jax.sampling.checkpoint import load_params_for_inference
from sato_jax.training import checkpointing
from sato_jax.training.loop import run_training

# One worker runs the whole module: its module fixture is built once (tests/conftest.py).
pytestmark = pytest.mark.xdist_group("train_scan_layers")

# Blocks to stack: two decoder blocks in the one level, two encoder self-attention layers. A
# constant learning rate, so that a run of fewer steps takes the same steps as a longer one.
SCAN_RUN = SMALL_RUN + [
    "model.levels=[2]",
    "model.encoder.num_layers=2",
    "train.schedule=constant",
    "checkpoint.every=2",
    "checkpoint.keep=3",
]


def _cfg(scan: bool, *extra: str):
    return load_config("configs/tiny.yaml", SCAN_RUN + [f"model.scan_layers={str(scan).lower()}", *extra])


def _single_device(tree):
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    return jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=device), tree)


@pytest.fixture(scope="module")
def unrolled_run(tmp_path_factory):
    """6 steps with unrolled blocks, checkpoints at steps 2, 4 and 6."""
    workdir = tmp_path_factory.mktemp("unrolled")
    return workdir, run_training(_cfg(False, "train.steps=6"), str(workdir), print_logs=False)


def test_a_run_resumes_across_layouts_both_ways_on_the_uninterrupted_losses(unrolled_run, tmp_path):
    _, full = unrolled_run
    first = run_training(_cfg(False, "train.steps=2"), str(tmp_path), print_logs=False)
    assert first.losses == {s: full.losses[s] for s in (1, 2)}
    # Unrolled checkpoint (step 2) → a scanned run: params and Adam moments are stacked on restore.
    scanned = run_training(_cfg(True, "train.steps=4"), str(tmp_path), resume=True, print_logs=False)
    assert scanned.start_step == 2 and list(scanned.losses) == [3, 4]
    np.testing.assert_allclose(
        [scanned.losses[s] for s in (3, 4)], [full.losses[s] for s in (3, 4)], rtol=1e-5
    )
    stored = ocp.StandardCheckpointer().metadata(
        checkpointing.params_state_dir(str(tmp_path / "checkpoints" / "4"))
    )
    assert layer_stacking.layout_of(stored.item_metadata["params"], _cfg(True).model) == "stacked"
    # Stacked checkpoint (step 4) → an unrolled run.
    unrolled = run_training(_cfg(False, "train.steps=6"), str(tmp_path), resume=True, print_logs=False)
    assert unrolled.start_step == 4 and list(unrolled.losses) == [5, 6]
    np.testing.assert_allclose(
        [unrolled.losses[s] for s in (5, 6)], [full.losses[s] for s in (5, 6)], rtol=1e-5
    )

    # Inference from the stacked step 4: unrolled params, and a config that says so.
    cfg, params = load_params_for_inference(str(tmp_path), step=4)
    assert cfg.model.scan_layers is False
    assert jax.tree.structure(params) == jax.tree.structure(param_shapes(_cfg(False).model))
    stacked_cfg = _cfg(True).model
    raw = checkpointing.load_params(
        str(tmp_path / "checkpoints" / "4"), _single_device(param_shapes(stacked_cfg))
    )
    expected = layer_stacking.unstack_layers(raw, stacked_cfg)
    assert all(jax.tree.leaves(jax.tree.map(lambda a, b: bool((a == b).all()), params, expected)))


def test_init_from_loads_the_other_layouts_params_converted(unrolled_run, tmp_path, capsys):
    source, _ = unrolled_run
    unrolled_cfg, scanned_cfg = _cfg(False).model, _cfg(True).model
    unrolled = checkpointing.load_params(str(source), _single_device(param_shapes(unrolled_cfg)))
    stacked = checkpointing.load_params(str(source), _single_device(param_shapes(scanned_cfg)), scanned_cfg)
    assert jax.tree.structure(stacked) == jax.tree.structure(param_shapes(scanned_cfg))
    expected = layer_stacking.stack_layers(unrolled, unrolled_cfg)
    assert all(jax.tree.leaves(jax.tree.map(lambda a, b: bool((a == b).all()), stacked, expected)))
    # Without the model's config the layouts are not matched: the one-line mismatch of before.
    with pytest.raises(checkpointing.CheckpointMismatchError, match="level0_blocks"):
        checkpointing.load_params(str(source), _single_device(param_shapes(scanned_cfg)))
    # The trainer's train.init_from: a scanned stage from the unrolled run.
    summary = run_training(
        _cfg(True, "train.steps=1", f"train.init_from={source}", "checkpoint.every=0"),
        str(tmp_path),
        print_logs=True,
    )
    assert summary.final_step == 1 and np.isfinite(summary.losses[1])
    assert "initialized params from" in capsys.readouterr().out
