"""The training loop's hooks (sato_jax.training.hooks) and how train_loop runs them, with fakes (no model)."""

from __future__ import annotations

import types

import jax
import numpy as np
import pytest

from sato_jax.training.hooks import CheckpointHook, Hook, LogHook, StepInfo, every, run_hooks
from sato_jax.training.loop import train_loop
from sato_jax.training.setup import TrainContext


def _info(step: int, total: int = 10, **fields) -> StepInfo:
    defaults = dict(state={}, metrics={}, batch_tokens=8, losses={}, interval_start=0.0)
    return StepInfo(step=step, total=total, **{**defaults, **fields})


class Recording(Hook):
    """Runs when ``due_steps`` holds the step; notes what it saw in ``seen`` (shared, in call order)."""

    def __init__(self, name, seen, due_steps=None, stop=None, restarts=False):
        self.name, self.seen, self.due_steps, self.stop = name, seen, due_steps, stop
        self.restarts_interval = restarts
        self.closed = 0

    def due(self, info):
        return self.due_steps is None or info.step in self.due_steps

    def run(self, info):
        self.seen.append((self.name, info.step, info.stop_reason, info.interval_start))
        return self.stop

    def close(self):
        self.closed += 1


def test_every_is_due_every_n_steps_and_at_the_last_step_only_then_when_n_is_0():
    assert [s for s in range(1, 11) if every(4, s, 10)] == [4, 8, 10]
    assert [s for s in range(1, 11) if every(0, s, 10)] == [10]


def test_due_hooks_run_in_order_and_the_later_ones_see_a_stop_reason():
    seen = []
    hooks = [
        Recording("a", seen),
        Recording("skipped", seen, due_steps={99}),
        Recording("stopper", seen, stop="SIGTERM"),
        Recording("b", seen, stop="later reason"),  # the first reason given is kept
    ]
    out = run_hooks(hooks, _info(3))
    assert [(name, step, reason) for name, step, reason, _ in seen] == [
        ("a", 3, None), ("stopper", 3, None), ("b", 3, "SIGTERM"),
    ]  # fmt: skip
    assert out.stop_reason == "SIGTERM"


def test_a_hook_that_restarts_the_interval_moves_its_start_for_the_hooks_after_it():
    seen = []
    hooks = [Recording("before", seen), Recording("eval", seen, restarts=True), Recording("after", seen)]
    out = run_hooks(hooks, _info(2, interval_start=0.0))
    starts = {name: start for name, _, _, start in seen}
    assert starts["before"] == 0.0 and starts["after"] > 0.0 and out.interval_start == starts["after"]


def test_log_hook_writes_the_mean_loss_of_the_steps_since_its_last_record():
    class Log:
        def __init__(self):
            self.records = []

        def write(self, record):
            self.records.append(record)

    bar, lines = types.SimpleNamespace(set_postfix=lambda **kw: None), []
    log = Log()
    hook = LogHook(log, bar, lines.append, log_every=3, start_step=4)  # a run resumed at step 4
    losses = {5: 1.0, 6: 2.0, 7: 4.0, 8: 6.0, 9: 8.0}
    metrics = {"loss": np.float32(0), "grad_norm": np.float32(1), "lr": np.float32(1e-3), "tokens": 4.0}
    for step in range(5, 10):
        info = _info(step, total=9, metrics={**metrics, "loss": np.float32(losses[step])}, losses=losses)
        if hook.due(info):
            hook.run(info)
    # Due at the first step of this call (5), every 3 (6, 9) and at the last (9).
    assert [(r["step"], r["loss"], r["loss_mean"]) for r in log.records] == [
        (5, 1.0, 1.0), (6, 2.0, 2.0), (9, 8.0, 6.0),
    ]  # fmt: skip
    assert lines[0].startswith("step 5/9 loss 1.000000 grad_norm 1.0000 lr 0.001 tokens/s ")


def test_checkpoint_hook_is_due_every_n_steps_at_the_last_and_when_the_run_stops():
    hook = CheckpointHook(manager=None, train_iter=None, say=print, every_steps=5, initial=None)
    assert [s for s in range(1, 13) if hook.due(_info(s, total=12))] == [5, 10, 12]
    assert hook.due(_info(7, total=12, stop_reason="SIGTERM"))


class _FakeStep:
    """Stands in for the jitted train step: ``lower(...).compile()`` is itself; a step adds 1 to
    ``state["step"]`` and reports loss = that step (NaN at ``nan_at``)."""

    def __init__(self, nan_at=None):
        self.nan_at = nan_at

    def lower(self, state, batch):
        return self

    def compile(self):
        return self

    def __call__(self, state, batch):
        step = state["step"] + 1
        loss = np.float32("nan") if step == self.nan_at else np.float32(step)
        metrics = {"loss": loss, "grad_norm": np.float32(1), "finite": np.bool_(np.isfinite(loss))}
        return {"step": step}, metrics


def _context(steps: int, train_step) -> TrainContext:
    mesh = jax.sharding.Mesh(np.asarray(jax.devices()[:1]), ("data",))
    batch = {
        "inputs": np.zeros((1, 4), np.int32),
        "targets": np.zeros((1, 4), np.int32),
        "loss_mask": np.ones((1, 4), np.float32),
        "points": np.zeros((1, 2, 6), np.float32),
    }
    manager = types.SimpleNamespace(wait_until_finished=lambda: None, latest_step=lambda: None, directory="d")
    return TrainContext(
        cfg=types.SimpleNamespace(train=types.SimpleNamespace(steps=steps)),
        train_step=train_step,
        eval_step=None,
        data_sharding=jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("data")),
        manager=manager,
        train_iter=iter([batch] * steps),
        dataset_factory=None,
        metrics_log=None,
        ids_log=None,
        bar=types.SimpleNamespace(update=lambda n: None),
        say=lambda line: None,
        start_step=0,
        restored=False,
    )


def test_train_loop_runs_an_added_hook_after_every_step_and_returns_the_state():
    seen = []
    hook = Recording("mine", seen)
    state, run = train_loop(_context(3, _FakeStep()), {"step": 0}, [hook])
    assert [step for _, step, _, _ in seen] == [1, 2, 3]
    assert state == {"step": 3} and run.final_step == 3 and run.stopped_by is None
    assert run.losses == {1: 1.0, 2: 2.0, 3: 3.0} and hook.closed == 1


def test_a_hook_stop_reason_ends_train_loop_after_that_step():
    seen = []
    hooks = [Recording("stopper", seen, due_steps={2}, stop="SIGTERM"), Recording("after", seen)]
    state, run = train_loop(_context(5, _FakeStep()), {"step": 0}, hooks)
    assert run.final_step == 2 and run.stopped_by == "SIGTERM" and state == {"step": 2}
    assert seen[-1] == ("after", 2, "SIGTERM", seen[-1][3])  # the step's later hooks still ran


def test_hooks_are_closed_when_a_step_diverges():
    from sato_jax.training.loop import TrainingDiverged

    seen = []
    hook = Recording("mine", seen)
    with pytest.raises(TrainingDiverged, match="step 2: loss=nan"):
        train_loop(_context(4, _FakeStep(nan_at=2)), {"step": 0}, [hook])
    assert [step for _, step, _, _ in seen] == [1] and hook.closed == 1  # step 2 reached no hook
