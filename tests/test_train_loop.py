"""The training loop (sato_jax.training.loop) end to end in-process, with the real model and data pipeline."""

from __future__ import annotations

import json
import os

import jax
import numpy as np
import pytest
from train_helpers import SMALL_RUN

from sato_jax.config import ConfigError, load_config
from sato_jax.training import checkpointing
from sato_jax.training.loop import TrainingDiverged, run_training, sato_dataset, sato_model_parts
from sato_jax.training.loss import masked_cross_entropy_sum
from sato_jax.training.preemption import StopRequest

# One worker runs the whole module: its module fixture is built once (tests/conftest.py).
pytestmark = pytest.mark.xdist_group("train_loop")

OVERRIDES = SMALL_RUN


def _cfg(*extra):
    return load_config("configs/tiny.yaml", OVERRIDES + list(extra))


class StopAfter:
    """Dataset factory that requests a stop (as SIGTERM would) while the n-th train batch is drawn."""

    def __init__(self, stop: StopRequest, n: int):
        self.stop, self.n = stop, n

    def __call__(self, cfg, split):
        inner = sato_dataset(cfg, split)
        if split != "train":
            return inner
        outer = self

        class Wrapped:
            drawn = 0

            def __next__(self):
                Wrapped.drawn += 1
                if Wrapped.drawn == outer.n:
                    outer.stop.request("SIGTERM")
                return next(inner)

            def get_state(self):
                return inner.get_state()

            def set_state(self, state):
                inner.set_state(state)

        return Wrapped()


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    workdir = tmp_path_factory.mktemp("a")
    summary = run_training(_cfg("train.steps=13", "train.eval_every=13"), str(workdir), print_logs=False)
    return workdir, summary


def test_resume_after_a_stop_reproduces_the_uninterrupted_losses_bit_for_bit(uninterrupted, tmp_path):
    _, full = uninterrupted
    cfg = _cfg("train.steps=13", "train.eval_every=13")
    stop = StopRequest()
    first = run_training(cfg, str(tmp_path), stop=stop, dataset_factory=StopAfter(stop, 3), print_logs=False)
    assert first.stopped_by == "SIGTERM" and first.final_step == 3 and first.last_checkpoint == 3
    second = run_training(cfg, str(tmp_path), resume=True, print_logs=False)
    assert second.start_step == 3 and second.final_step == 13
    assert list(second.losses) == list(range(4, 14))  # the next 10 steps
    assert {**first.losses, **second.losses} == full.losses  # float equality: bit-for-bit
    assert second.eval_losses == full.eval_losses


def test_metrics_jsonl_config_and_tensorboard_are_written(uninterrupted):
    workdir, summary = uninterrupted
    records = [json.loads(line) for line in open(workdir / "metrics.jsonl")]
    steps = [r for r in records if "loss" in r]
    assert [r["step"] for r in steps] == list(range(1, 14))
    assert all(r["tokens_per_s"] > 0 and np.isfinite(r["loss"]) for r in steps)
    assert [r["loss"] for r in steps] == [summary.losses[s] for s in range(1, 14)]
    evals = [r for r in records if "eval_loss" in r]
    assert len(evals) == 1 and evals[0]["step"] == 13 and np.isfinite(evals[0]["eval_loss"])
    assert load_config(str(workdir / "config.yaml")) == _cfg("train.steps=13", "train.eval_every=13")
    assert any(name.startswith("events.out.tfevents") for name in os.listdir(workdir / "tensorboard"))
    assert (
        checkpointing.make_checkpoint_manager(str(workdir / "checkpoints"), _cfg().checkpoint).latest_step()
        == 13
    )


def test_existing_checkpoints_without_resume_are_refused(uninterrupted):
    workdir, _ = uninterrupted
    with pytest.raises(ConfigError, match="--resume"):
        run_training(_cfg("train.steps=13"), str(workdir), print_logs=False)


def test_resume_with_another_model_is_one_error_and_leaves_the_run_as_it_was(uninterrupted, tmp_path):
    """A --resume whose config builds another model is refused before anything is written: the
    error names the first parameter that differs, the run's config.yaml keeps its bytes and every
    checkpoint stays where it was (none is taken for broken and moved aside)."""
    import shutil

    workdir = tmp_path / "run"
    shutil.copytree(uninterrupted[0], workdir)
    config_before = (workdir / "config.yaml").read_bytes()
    steps_before = sorted(os.listdir(workdir / "checkpoints"))
    with pytest.raises(
        ConfigError, match=r"holds another model than this config's \(parameter .* has shape"
    ) as err:
        run_training(_cfg("train.steps=20", "model.width=64"), str(workdir), resume=True, print_logs=False)
    assert "\n" not in str(err.value) and "config.yaml is left as it was" in str(err.value)
    assert (workdir / "config.yaml").read_bytes() == config_before
    assert sorted(os.listdir(workdir / "checkpoints")) == steps_before


def test_init_from_starts_from_the_source_params(uninterrupted, tmp_path):
    source, _ = uninterrupted
    cfg = _cfg("train.steps=1", f"train.init_from={source}")
    summary = run_training(cfg, str(tmp_path), print_logs=False)
    # Step 1's loss is the source's final params on the first batch of a fresh pipeline.
    mesh = jax.sharding.Mesh(np.asarray(jax.devices()[:1]).reshape(1, 1, 1), ("data", "fsdp", "tensor"))
    parts = sato_model_parts(cfg.model, mesh)
    abstract = jax.eval_shape(
        parts.init,
        jax.random.PRNGKey(0),
        jax.ShapeDtypeStruct((1, cfg.data.window), np.int32),
        jax.ShapeDtypeStruct((1, cfg.data.num_points, 6), np.float32),
    )
    abstract = jax.tree.map(
        lambda a: jax.ShapeDtypeStruct(
            a.shape, a.dtype, sharding=jax.sharding.SingleDeviceSharding(jax.devices()[0])
        ),
        abstract,
    )
    params = checkpointing.load_params(str(source), abstract)
    batch = next(sato_dataset(cfg, "train"))  # the trainer's own pipeline
    with jax.set_mesh(mesh):
        logits = jax.jit(parts.apply)(params, batch["inputs"], batch["points"])
    loss_sum, count = masked_cross_entropy_sum(logits, batch["targets"], batch["loss_mask"])
    np.testing.assert_allclose(summary.losses[1], float(loss_sum / count), rtol=1e-5)


def test_every_data_iterator_the_loop_opens_is_closed(tmp_path):
    opened = []

    def recording(cfg, split):
        it = sato_dataset(cfg, split)
        close = it.close
        record = {"split": split, "closed": False}

        def closing():
            record["closed"] = True
            close()

        it.close = closing  # instance attribute: the loop calls it.close()
        opened.append(record)
        return it

    cfg = _cfg("train.steps=4", "train.eval_every=2", "train.eval_batches=1")
    run_training(cfg, str(tmp_path), dataset_factory=recording, print_logs=False)
    assert [r["split"] for r in opened] == ["train", "eval", "eval"]  # evals after steps 2 and 4
    assert all(r["closed"] for r in opened), opened


def test_non_finite_loss_stops_with_a_clear_error_and_keeps_the_last_good_checkpoint(tmp_path):
    cfg = _cfg("train.steps=6", "checkpoint.every=1", "checkpoint.async_save=false")

    def poisoned(cfg, split):
        inner = sato_dataset(cfg, split)

        class NaNAtFour:
            drawn = 0

            def __next__(self):
                NaNAtFour.drawn += 1
                batch = next(inner)
                if NaNAtFour.drawn == 4:
                    batch = {**batch, "points": np.full_like(batch["points"], np.nan)}
                return batch

            def get_state(self):
                return inner.get_state()

            def set_state(self, state):
                inner.set_state(state)

        return NaNAtFour()

    with pytest.raises(TrainingDiverged, match=r"step 4: loss=nan .*last good checkpoint is step 3"):
        run_training(cfg, str(tmp_path), dataset_factory=poisoned, print_logs=False)
    manager = checkpointing.make_checkpoint_manager(str(tmp_path / "checkpoints"), cfg.checkpoint)
    assert manager.all_steps() == [2, 3]  # keep=2 of the tiny config; nothing saved for step 4


def test_resume_skips_a_corrupted_newest_checkpoint_and_logs_each_step_once(uninterrupted, tmp_path, capsys):
    _, full = uninterrupted
    cfg = _cfg("train.steps=13", "checkpoint.every=2", "checkpoint.keep=3")
    stop = StopRequest()
    run_training(cfg, str(tmp_path), stop=stop, dataset_factory=StopAfter(stop, 4), print_logs=False)
    for root, _, files in os.walk(tmp_path / "checkpoints" / "4" / "state"):
        for name in files:  # the step directory stays "complete"; its data is garbage
            with open(os.path.join(root, name), "wb") as f:
                f.write(b"\0garbage")
    resumed = run_training(cfg, str(tmp_path), resume=True, progress=False)
    out = capsys.readouterr().out
    assert "warning: skipping checkpoint step 4 (it does not restore:" in out
    assert (tmp_path / "checkpoints" / "skipped-4-0").is_dir() and "moved the broken checkpoint" in out
    assert resumed.start_step == 2 and list(resumed.losses) == list(range(3, 14))
    assert all(resumed.losses[s] == full.losses[s] for s in range(3, 14))  # bit-exact from step 2
    steps = [json.loads(line)["step"] for line in open(tmp_path / "metrics.jsonl")]
    assert steps == list(range(1, 14))  # the first run's records of steps 3 and 4 were re-run: dropped


def test_resume_when_no_checkpoint_restores_is_an_error_naming_each(tmp_path):
    cfg = _cfg("train.steps=2", "checkpoint.every=1")
    run_training(cfg, str(tmp_path), print_logs=False)
    for step in ("1", "2"):
        for root, _, files in os.walk(tmp_path / "checkpoints" / step / "state"):
            for name in files:
                open(os.path.join(root, name), "wb").close()
    with pytest.raises(
        checkpointing.CheckpointNotFoundError, match=r"no checkpoint .* restores \(step 2: .*step 1: "
    ):
        run_training(
            _cfg("train.steps=3", "checkpoint.every=1"), str(tmp_path), resume=True, print_logs=False
        )


def test_a_second_run_into_a_locked_workdir_is_refused(tmp_path):
    from sato_jax.training.workdir_lock import WorkdirLock, WorkdirLockedError

    with WorkdirLock(str(tmp_path)):
        with pytest.raises(WorkdirLockedError, match=f"{tmp_path} is in use by another training run"):
            run_training(_cfg("train.steps=1"), str(tmp_path), print_logs=False)
    assert not (tmp_path / "metrics.jsonl").exists() and not (tmp_path / "checkpoints").exists()
    run_training(_cfg("train.steps=1"), str(tmp_path), print_logs=False)  # released: runs
    assert not (tmp_path / "train.lock").exists()


PACKED_RUN = [
    "data.source=parametric",
    "data.mode=quad",
    "data.parametric.num_train=24",
    "data.parametric.num_heldout=6",
    "data.filters.min_faces=1",
    "data.filters.max_faces=200",
    "data.pack=true",
    "data.pack_slots=2",
    "data.window=240",  # parametric meshes are 56-412 tokens: short ones share a row, long ones are cropped
    "train.eval_every=4",
]


def test_a_packed_run_trains_and_resumes_bit_for_bit(tmp_path):
    cfg = _cfg(*PACKED_RUN, "train.steps=6")
    full = run_training(cfg, str(tmp_path / "a"), print_logs=False)
    assert all(np.isfinite(v) for v in full.losses.values()) and len(full.losses) == 6
    stop = StopRequest()
    first = run_training(
        cfg, str(tmp_path / "b"), stop=stop, dataset_factory=StopAfter(stop, 3), print_logs=False
    )
    assert first.final_step == 3
    second = run_training(cfg, str(tmp_path / "b"), resume=True, print_logs=False)
    assert {**first.losses, **second.losses} == full.losses  # float equality: bit-for-bit
    assert second.eval_losses == full.eval_losses


def test_an_eval_split_whose_meshes_are_all_filtered_out_gives_no_loss_not_a_perfect_zero():
    """Eval rows of rejected meshes are padding (no counted target): the eval loss is None (null
    in metrics.jsonl, a warning on the console), not 0 / 1 = 0.0."""
    import types

    from sato_jax.data.batch import batch_spec, padding_batch
    from sato_jax.training.device_mesh import build_device_mesh
    from sato_jax.training.hooks import EvalHook, StepInfo
    from sato_jax.training.loop import evaluate
    from sato_jax.training.sharding import batch_sharding

    cfg = _cfg("train.eval_batches=2")
    mesh = build_device_mesh(cfg.mesh)
    padding = padding_batch(batch_spec(2, cfg.data.window, cfg.data.num_points))

    def eval_step(params, batch):  # what the real one returns: (loss sum, counted targets)
        mask = batch["loss_mask"].astype(np.float32)
        return (mask * 3.0).sum(), mask.sum()

    ctx = types.SimpleNamespace(
        cfg=cfg, eval_step=eval_step, data_sharding=batch_sharding(mesh),
        dataset_factory=lambda cfg, split: iter([dict(padding), dict(padding)]),
    )  # fmt: skip
    assert evaluate(ctx, params=None) is None
    records, said = [], []
    hook = EvalHook(lambda p: evaluate(ctx, p), types.SimpleNamespace(write=records.append), said.append, 1)
    hook.run(
        StepInfo(
            step=5, total=5, state={"params": None}, metrics={}, batch_tokens=0, losses={}, interval_start=0.0
        )
    )
    assert records == [{"step": 5, "eval_loss": None}] and hook.losses == {5: None}
    assert said == ["warning: step 5: no eval loss: every held-out mesh was filtered out (data.filters)"]
