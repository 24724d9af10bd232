"""The training loop: config → sharded state → jitted steps → logs and checkpoints (SPEC §5).

``run_training(cfg, workdir)`` is what ``python -m sato_jax.train`` calls. The model and data come
from ``sato_jax.model.create`` and ``sato_jax.data.pipeline.make_dataset``; both are injectable
(``model_factory``, ``dataset_factory``) so the loop can be exercised with other components.

A run, top to bottom (MaxText-style setup, then loop):

1. :func:`run_training`: the mesh, the batch layout check and the train data (before anything is
   written), then the workdir lock;
2. :func:`~sato_jax.training.setup.setup_train_loop`: checkpoint manager, config.yaml, model, train state (fresh, restored
   with fallback to an older checkpoint, or ``train.init_from``), metrics log, jitted steps;
   it yields a :class:`TrainContext` and the train state;
3. :func:`train_loop`: draw a batch, run the step, check it is finite, then the hooks of
   ``sato_jax.training.hooks`` (logging, eval, preemption check, checkpoints), each due every N
   steps, with MFU / goodput and a profile trace when configured (``training.observe``). A new hook is a :class:`~sato_jax.training.hooks.Hook`
   added to the list :func:`_train_with_standard_hooks` builds: see that module's docstring.

The state a step changes (params, optimizer state, step) is passed in and returned; what a hook
accumulates (eval losses, the last checkpoint) lives on the hook; nothing is module-level.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import os
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import tqdm

from sato_jax.config import Config, ConfigError
from sato_jax.data.batch import device_keys, is_packed
from sato_jax.training import observe
from sato_jax.training.device_mesh import build_device_mesh, data_parallel_size
from sato_jax.training.hooks import (
    CheckpointHook,
    EvalHook,
    Hook,
    LogHook,
    PreemptionHook,
    StepInfo,
    run_hooks,
)
from sato_jax.training.preemption import StopRequest
from sato_jax.training.setup import ModelParts, TrainContext, setup_train_loop
from sato_jax.training.sharding import global_batch
from sato_jax.training.workdir_lock import WorkdirLock


class TrainingDiverged(RuntimeError):
    """Loss or gradient norm became NaN/Inf; the run stopped without saving the bad state."""


def sato_model_parts(model_cfg, mesh: jax.sharding.Mesh) -> ModelParts:
    """The real SATO model (``sato_jax.model``), parameters sharded by its logical-axis rules."""
    from sato_jax import model as sato_model
    from sato_jax.model import partitioning

    init, apply = sato_model.create(model_cfg)
    logical_specs = sato_model.param_logical_axes(model_cfg)
    return ModelParts(
        init=init,
        apply=apply,
        param_shardings=lambda _abstract: partitioning.logical_sharding(logical_specs, mesh),
    )


def sato_dataset(cfg: Config, split: str):
    """The Grain pipeline of ``sato_jax.data.pipeline`` for this process."""
    from sato_jax.data import pipeline

    return pipeline.make_dataset(
        cfg.data,
        split=split,
        global_batch_size=cfg.train.batch_size,
        pack_align=math.prod(cfg.model.shortening),  # packed meshes start on the hourglass's pooling grid
        eval_every=cfg.train.eval_every,
    )


@dataclasses.dataclass
class TrainSummary:
    start_step: int
    final_step: int
    stopped_by: str | None  # None (finished), or the signal / reason that stopped it
    losses: dict[int, float]  # step → loss of that step, for the steps run in this call
    eval_losses: dict[int, float | None]  # None: no held-out target counted (all filtered out)
    last_checkpoint: int | None


def check_batch_layout(cfg: Config, mesh: jax.sharding.Mesh) -> None:
    global_bs, accum = cfg.train.batch_size, cfg.train.grad_accum
    dp = data_parallel_size(mesh)
    if global_bs % (dp * accum):
        raise ConfigError(
            f"train.batch_size={global_bs} must be divisible by data*fsdp*grad_accum = {dp}*{accum} "
            f"(mesh {dict(mesh.shape)})"
        )
    if global_bs % jax.process_count():
        raise ConfigError(f"train.batch_size={global_bs} is not divisible by {jax.process_count()} processes")
    if cfg.data.batch_size is not None and cfg.data.batch_size * jax.process_count() != global_bs:
        raise ConfigError(
            f"data.batch_size={cfg.data.batch_size} per process × {jax.process_count()} processes "
            f"!= train.batch_size={global_bs} (leave data.batch_size unset to derive it)"
        )


def _close_iterator(iterator) -> None:
    """Close a data iterator that can be closed (the Grain pipeline's; injected test ones may not)."""
    close = getattr(iterator, "close", None)
    if callable(close):
        close()


def _next_batch(iterator, split: str, on_draw: Callable | None = None, keep_all: bool = False) -> dict:
    try:
        batch = next(iterator)
    except StopIteration:
        raise RuntimeError(f"the {split} data iterator ran out of batches") from None
    if on_draw is not None:
        on_draw(batch)  # sees the whole batch (example_id included) before the model's keys are picked
    keys = device_keys(pack=is_packed(batch))  # the eval split is never packed
    missing = [k for k in keys if k not in batch]
    if missing:
        raise KeyError(f"{split} batch lacks {missing}; it has {sorted(batch)}")
    return dict(batch) if keep_all else {k: batch[k] for k in keys}


def _say(line: str) -> None:
    """A log line on stdout that does not break a tqdm bar; every process prints its own."""
    tqdm.tqdm.write(line)


def run_training(
    cfg: Config,
    workdir: str,
    *,
    resume: bool = False,
    stop: StopRequest | None = None,
    progress: bool = True,
    tensorboard: bool = True,
    print_logs: bool = True,
    model_factory: Callable[[Any, jax.sharding.Mesh], ModelParts] = sato_model_parts,
    dataset_factory: Callable[[Config, str], Any] = sato_dataset,
    devices: list | None = None,
) -> TrainSummary:
    """Train ``cfg.train.steps`` steps in ``workdir`` (metrics.jsonl, tensorboard/, checkpoints/, config.yaml).

    Checkpoints go to ``cfg.checkpoint.dir`` when set (any path Orbax can write, e.g. gs://).

    ``resume=True`` continues from the newest complete checkpoint (bit-exact on the same topology);
    without a checkpoint it starts at step 0. Without ``resume`` an existing checkpoint is an error.
    ``stop``: a :class:`StopRequest` (installed signal handlers); when requested the loop saves and returns.
    """
    run_start = time.perf_counter()  # goodput's wall time starts here
    workdir = os.path.abspath(workdir)
    writer = jax.process_index() == 0
    stop = stop if stop is not None else StopRequest()
    mesh = build_device_mesh(cfg.mesh, devices)
    check_batch_layout(cfg, mesh)

    say = _say if print_logs else (lambda line: None)
    # The data resolve before anything is written: a missing data.path, an empty split or a source
    # whose every mesh is rejected (the first batch of a fresh run) raises DataError and leaves no
    # workdir behind. A resumed run draws its first batch after restoring the iterator.
    with jax.set_mesh(mesh):
        train_iter = dataset_factory(cfg, "train")
    try:
        first_batch, first_wait_s = None, 0.0
        if not resume or not os.path.isdir(workdir):
            t0 = time.perf_counter()
            first_batch = _next_batch(train_iter, "train", keep_all=True)
            first_wait_s = time.perf_counter() - t0
        if writer:
            os.makedirs(workdir, exist_ok=True)
        # One run per workdir: process 0 holds the lock for all processes (they share the workdir).
        with WorkdirLock(workdir, warn=say) if writer else contextlib.nullcontext():
            with setup_train_loop(
                cfg,
                workdir,
                mesh,
                train_iter,
                resume=resume,
                progress=progress,
                tensorboard=tensorboard,
                say=say,
                model_factory=model_factory,
                dataset_factory=dataset_factory,
            ) as (ctx, state):
                # A restored run's first batch comes from the restored iterator position.
                if ctx.restored:
                    first_batch, first_wait_s = None, 0.0
                clock = RunClock(run_start, first_wait_s)
                return _train_with_standard_hooks(ctx, state, stop, first_batch, clock)
    finally:
        _close_iterator(train_iter)  # after the manager closed (its async saves read the iterator)


class RunClock(NamedTuple):
    """When the run started (``time.perf_counter()``) and how long drawing a fresh run's first batch
    took (before the loop: goodput's data wait)."""

    start: float
    first_batch_wait_s: float = 0.0


def _train_with_standard_hooks(
    ctx: TrainContext, state: dict, stop: StopRequest, first_batch, clock: RunClock | None = None
) -> TrainSummary:
    """:func:`train_loop` with the standard hooks, in their order (see ``sato_jax.training.hooks``),
    with goodput / MFU logging (``train.log_mfu_goodput``) and a profile (``train.profile_steps``)."""
    cfg = ctx.cfg
    evaluation = EvalHook(functools.partial(evaluate, ctx), ctx.metrics_log, ctx.say, cfg.train.eval_every)
    checkpoints = CheckpointHook(
        ctx.manager, ctx.train_iter, ctx.say, cfg.checkpoint.every, initial=ctx.start_step or None
    )
    logs = LogHook(ctx.metrics_log, ctx.bar, ctx.say, cfg.train.log_every, ctx.start_step)
    hooks = [
        logs,
        evaluation,
        PreemptionHook(stop),
        checkpoints,  # after the preemption check: a stop saves this step
    ]
    if cfg.train.log_mfu_goodput:
        clock = clock or RunClock(time.perf_counter())
        hooks = observe.with_goodput(ctx, hooks, logs, clock.start, clock.first_batch_wait_s)
    if cfg.train.profile_steps:
        hooks.append(observe.profile_hook(ctx))
    _, run = train_loop(ctx, state, hooks, first_batch)
    return TrainSummary(
        start_step=ctx.start_step,
        final_step=run.final_step,
        stopped_by=run.stopped_by,
        losses=run.losses,
        eval_losses=evaluation.losses,
        last_checkpoint=checkpoints.last_step,
    )


class LoopResult(NamedTuple):
    """What :func:`train_loop` ran: ``losses``: step → loss of each step it ran."""

    final_step: int
    stopped_by: str | None  # None (finished), or the stop reason a hook gave
    losses: dict[int, float]


def train_loop(
    ctx: TrainContext, state: dict, hooks: Sequence[Hook], first_batch: dict | None = None
) -> tuple[dict, LoopResult]:
    """Run steps ``ctx.start_step + 1 ..`` ``train.steps`` from ``state``; returns the last state and
    what ran.

    After each step the due ``hooks`` run in order (:func:`sato_jax.training.hooks.run_hooks`); a
    hook's stop reason ends the loop after that step. ``first_batch``: step 1's batch, already
    drawn whole (a fresh run draws it before the workdir exists). A non-finite loss or gradient
    norm raises :class:`TrainingDiverged` before anything of that step is saved or logged. On
    return the last checkpoint save has finished.
    """
    with contextlib.ExitStack() as stack:
        for hook in hooks:
            stack.callback(hook.close)
        step, total = ctx.start_step, ctx.cfg.train.steps
        losses: dict[int, float] = {}
        compiled, stopped_by = None, None
        interval_start = time.perf_counter()
        while step < total:
            batch, data_wait_s = _train_batch(ctx, step, first_batch)
            first_batch = None
            compile_s = 0.0
            if compiled is None:
                t0 = time.perf_counter()
                compiled = ctx.train_step.lower(state, batch).compile()
                compile_s = time.perf_counter() - t0
                ctx.say(f"compiled the train step in {compile_s:.1f} s")
                interval_start = time.perf_counter()  # compiling is not training throughput
            t0 = time.perf_counter()
            with jax.profiler.StepTraceAnnotation("train", step_num=step + 1):  # a no-op unless tracing
                state, metrics = compiled(state, batch)
                metrics = jax.device_get(metrics)  # the one host sync per step
            step_s = time.perf_counter() - t0
            if not metrics["finite"]:
                raise _diverged(ctx.manager, step + 1, metrics)
            step += 1
            losses[step] = float(metrics["loss"])
            ctx.bar.update(1)
            times = {"data_wait": data_wait_s, "compile": compile_s, "step": step_s}
            info = StepInfo(
                step, total, state, metrics, batch["inputs"].size, losses, interval_start,
                times=times, compiled=compiled,
            )  # fmt: skip
            info = run_hooks(hooks, info)
            interval_start = info.interval_start
            if info.stop_reason is not None:
                stopped_by = info.stop_reason
                break
        ctx.manager.wait_until_finished()
    return state, LoopResult(final_step=step, stopped_by=stopped_by, losses=losses)


def _train_batch(ctx: TrainContext, step: int, first_batch: dict | None) -> tuple[dict, float]:
    """Step ``step + 1``'s global batch: ``first_batch`` when given, else the train iterator's next;
    its example ids go to ``ctx.ids_log`` (when kept) from the whole batch as drawn. Also returns
    the seconds spent blocked drawing it (goodput's data wait)."""
    on_draw = functools.partial(ctx.ids_log.write, step + 1) if ctx.ids_log is not None else None
    source = iter([first_batch]) if first_batch is not None else ctx.train_iter
    t0 = time.perf_counter()
    host_batch = _next_batch(source, "train", on_draw)
    waited = time.perf_counter() - t0
    return global_batch(host_batch, ctx.data_sharding), waited


def _diverged(manager, step: int, metrics) -> TrainingDiverged:
    """The error for a non-finite step ``step``, naming the last good checkpoint (saves finished first)."""
    manager.wait_until_finished()
    last_good = manager.latest_step()
    where = (
        f"The last good checkpoint is step {last_good} in {manager.directory}"
        if last_good is not None
        else "No checkpoint had been saved yet"
    )
    return TrainingDiverged(
        f"step {step}: loss={float(metrics['loss'])} grad_norm={float(metrics['grad_norm'])} "
        f"is not finite; stopped without saving. {where}"
    )


def evaluate(ctx: TrainContext, params) -> float | None:
    """Mean held-out loss of ``params`` over up to ``train.eval_batches`` batches of a fresh eval
    iterator (a small split: what there is); the iterator is closed afterwards. None when no eval
    target was counted (every held-out mesh filtered out), where 0 / 1 read as a perfect 0.0."""
    eval_iter = ctx.dataset_factory(ctx.cfg, "eval")
    loss_sum = count = 0.0
    try:
        for _ in range(ctx.cfg.train.eval_batches):
            try:
                batch = global_batch(_next_batch(eval_iter, "eval"), ctx.data_sharding)
            except RuntimeError:
                break  # a small held-out split: evaluate what there is
            s, c = jax.device_get(ctx.eval_step(params, batch))
            loss_sum, count = loss_sum + float(s), count + float(c)
    finally:
        _close_iterator(eval_iter)  # stops its prefetch thread and worker processes
    return loss_sum / count if count else None
