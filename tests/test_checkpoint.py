"""Orbax checkpoints of the train state + Grain iterator position (sato_jax.training.checkpointing)."""

from __future__ import annotations

import os

import grain
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sato_jax.config import load_config
from sato_jax.data.pipeline import make_dataset
from sato_jax.training import checkpointing
from sato_jax.training.config import CheckpointConfig


def _state(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    return {
        "step": jnp.asarray(seed, jnp.int32),
        "params": {
            "w": jnp.asarray(rng.normal(size=(4, 3)), jnp.float32),
            "b": jnp.zeros((3,), jnp.bfloat16),
        },
        "opt_state": (jnp.asarray(rng.normal(size=(4, 3)), jnp.float32),),
    }


def _abstract(state: dict) -> dict:
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=device), state)


def _grain_iterator():
    return iter(grain.MapDataset.range(100).shuffle(seed=3).to_iter_dataset())


@pytest.mark.parametrize("async_save", [True, False])
def test_state_and_grain_iterator_round_trip(tmp_path, async_save):
    manager = checkpointing.make_checkpoint_manager(
        str(tmp_path), CheckpointConfig(keep=2, async_save=async_save)
    )
    state, it = _state(5), _grain_iterator()
    for _ in range(7):
        next(it)
    checkpointing.save_checkpoint(manager, 5, state, it)
    expected_next = [next(it) for _ in range(5)]  # the live iterator moves on while the save runs
    manager.wait_until_finished()

    fresh = _grain_iterator()
    restored, step = checkpointing.restore_checkpoint(manager, _abstract(state), fresh)
    assert step == 5
    for a, b in zip(jax.tree.leaves(restored), jax.tree.leaves(state)):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert [next(fresh) for _ in range(5)] == expected_next


def test_keep_n_deletes_old_steps_and_ignores_unfinished_ones(tmp_path):
    manager = checkpointing.make_checkpoint_manager(str(tmp_path), CheckpointConfig(keep=2, async_save=False))
    for step in (1, 2, 3):
        checkpointing.save_checkpoint(manager, step, _state(step), None)
    # What a SIGKILL during an async save leaves behind: a temporary directory, never renamed.
    os.makedirs(tmp_path / "4.orbax-checkpoint-tmp-1700000000000000")
    reopened = checkpointing.make_checkpoint_manager(
        str(tmp_path), CheckpointConfig(keep=2, async_save=False)
    )
    assert reopened.all_steps() == [2, 3] and reopened.latest_step() == 3
    restored, step = checkpointing.restore_checkpoint(reopened, _abstract(_state(3)), None)
    assert step == 3 and int(restored["step"]) == 3


def test_checkpoint_with_the_legacy_rng_entry_still_resumes_without_it(tmp_path):
    # Earlier versions kept an (unused) "rng" key in the train state; their checkpoints must resume.
    manager = checkpointing.make_checkpoint_manager(str(tmp_path), CheckpointConfig(async_save=False))
    state = _state(4)
    checkpointing.save_checkpoint(manager, 4, {**state, "rng": jax.random.PRNGKey(4)}, None)
    restored, step = checkpointing.restore_checkpoint(manager, _abstract(state), None)
    assert step == 4 and sorted(restored) == sorted(state)
    np.testing.assert_array_equal(np.asarray(restored["params"]["w"]), np.asarray(state["params"]["w"]))


def test_restore_fails_when_the_checkpoint_lacks_an_entry_of_the_state(tmp_path):
    manager = checkpointing.make_checkpoint_manager(str(tmp_path), CheckpointConfig(async_save=False))
    state = _state(2)
    checkpointing.save_checkpoint(manager, 2, state, None)
    with pytest.raises(ValueError, match="extra"):
        checkpointing.restore_checkpoint(manager, _abstract({**state, "extra": jnp.zeros(3)}), None)


def test_resume_without_checkpoint_names_the_directory(tmp_path):
    manager = checkpointing.make_checkpoint_manager(str(tmp_path / "ck"), CheckpointConfig())
    with pytest.raises(checkpointing.CheckpointNotFoundError, match="no complete checkpoint in .*ck"):
        checkpointing.restore_checkpoint(manager, _abstract(_state(0)), None)


def test_data_pipeline_iterator_resumes_at_the_saved_batch(tmp_path):
    cfg = load_config(
        "configs/tiny.yaml",
        ["data.window=32", "data.num_points=8", "data.procedural.num_meshes=8", "train.batch_size=2"],
    )
    manager = checkpointing.make_checkpoint_manager(str(tmp_path), CheckpointConfig(async_save=False))
    it = make_dataset(
        cfg.data, split="train", global_batch_size=cfg.train.batch_size, process_index=0, process_count=1
    )
    next(it)
    checkpointing.save_checkpoint(manager, 1, _state(1), it)
    expected = next(it)
    fresh = make_dataset(
        cfg.data, split="train", global_batch_size=cfg.train.batch_size, process_index=0, process_count=1
    )
    checkpointing.restore_checkpoint(manager, _abstract(_state(1)), fresh)
    got = next(fresh)
    for key in expected:
        np.testing.assert_array_equal(got[key], expected[key])


def test_load_params_from_workdir_checkpoints_dir_or_step_dir(tmp_path):
    manager = checkpointing.make_checkpoint_manager(
        str(tmp_path / "run" / "checkpoints"), CheckpointConfig(async_save=False)
    )
    for step in (2, 4):
        checkpointing.save_checkpoint(manager, step, _state(step), None)
    manager.close()
    want = _state(4)["params"]
    abstract = _abstract(_state(0))["params"]
    for path in (tmp_path / "run", tmp_path / "run" / "checkpoints", tmp_path / "run" / "checkpoints" / "4"):
        params = checkpointing.load_params(str(path), abstract)
        for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(want)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    older = checkpointing.load_params(str(tmp_path / "run" / "checkpoints" / "2"), abstract)
    np.testing.assert_array_equal(np.asarray(older["w"]), np.asarray(_state(2)["params"]["w"]))


def test_load_params_errors_name_the_problem(tmp_path):
    abstract = _abstract(_state(0))["params"]
    with pytest.raises(checkpointing.CheckpointNotFoundError, match="does not exist"):
        checkpointing.load_params(str(tmp_path / "missing"), abstract)
    os.makedirs(tmp_path / "empty")
    with pytest.raises(checkpointing.CheckpointNotFoundError, match="no complete checkpoint"):
        checkpointing.load_params(str(tmp_path / "empty"), abstract)
    manager = checkpointing.make_checkpoint_manager(str(tmp_path / "ck"), CheckpointConfig(async_save=False))
    checkpointing.save_checkpoint(manager, 1, _state(1), None)
    wrong = {**abstract, "w": jax.ShapeDtypeStruct((5, 3), jnp.float32, sharding=abstract["w"].sharding)}
    with pytest.raises(
        checkpointing.CheckpointMismatchError, match=r"parameter \['w'\] has shape \(4, 3\).* but \(5, 3\)"
    ):
        checkpointing.load_params(str(tmp_path / "ck"), wrong)
    extra = {**abstract, "z": jax.ShapeDtypeStruct((2,), jnp.float32, sharding=abstract["w"].sharding)}
    with pytest.raises(checkpointing.CheckpointMismatchError, match=r"\['z'\].*not in the checkpoint"):
        checkpointing.load_params(str(tmp_path / "ck"), extra)


def test_load_params_resolves_relative_paths_and_the_recorded_checkpoint_dir(tmp_path, monkeypatch):
    # A workdir whose config.yaml records checkpoint.dir elsewhere (what train writes for gs:// runs).
    elsewhere = tmp_path / "bucket" / "ck"
    manager = checkpointing.make_checkpoint_manager(str(elsewhere), CheckpointConfig(async_save=False))
    checkpointing.save_checkpoint(manager, 3, _state(3), None)
    manager.close()
    workdir = tmp_path / "runs" / "stage1"
    workdir.mkdir(parents=True)
    (workdir / "config.yaml").write_text(f"checkpoint:\n  dir: {elsewhere}\n")
    monkeypatch.chdir(tmp_path)
    assert checkpointing.params_state_dir("runs/stage1") == elsewhere / "3" / "state"
    params = checkpointing.load_params("runs/stage1", _abstract(_state(0))["params"])
    np.testing.assert_array_equal(np.asarray(params["w"]), np.asarray(_state(3)["params"]["w"]))
