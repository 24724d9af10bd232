"""The training loop: config → sharded state → jitted steps → logs and checkpoints (SPEC §5).

``run_training(cfg, workdir)`` is what ``python -m sato_jax.train`` calls. The model and data come
from ``sato_jax.model.create`` and ``sato_jax.data.pipeline.make_dataset``; both are injectable
(``model_factory``, ``dataset_factory``) so the loop can be exercised with other components.

Over ~300 lines on purpose: one run's lifecycle (data first, then the workdir lock, restore with
fallback, init_from, the step loop with logging / eval / checkpoints / preemption) reads top to
bottom here; the pieces with their own job (checkpointing, metrics log, lock, sharding, steps)
live in their own modules.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import os
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import numpy as np
import tqdm
from jax.experimental import multihost_utils

from sato_jax.config import Config, ConfigError, dump_config
from sato_jax.data.batch import device_keys, is_packed
from sato_jax.training import checkpointing
from sato_jax.training.device_mesh import build_device_mesh, data_parallel_size
from sato_jax.training.example_ids import ExampleIdLog
from sato_jax.training.metrics_log import MetricsLog, make_progress_bar
from sato_jax.training.optimizer import make_lr_schedule, make_optimizer
from sato_jax.training.preemption import StopRequest
from sato_jax.training.sharding import batch_sharding, global_batch, init_sharded_state, replicated
from sato_jax.training.train_step import jit_train_step, make_eval_step, make_init_state
from sato_jax.training.workdir_lock import WorkdirLock


class TrainingDiverged(RuntimeError):
    """Loss or gradient norm became NaN/Inf; the run stopped without saving the bad state."""


@dataclasses.dataclass
class ModelParts:
    """What the loop needs from a model: pure init/apply and the params' NamedShardings.

    ``init(rng, tokens [B,L] int32, points [B,P,6] f32) -> params``;
    ``apply(params, tokens, points) -> logits [B,L,V] f32``;
    ``param_shardings(abstract_params) -> tree of NamedSharding``;
    ``context()``: entered around tracing/compiling/running (e.g. logical-axis rules).
    """

    init: Callable
    apply: Callable
    param_shardings: Callable[[Any], Any]
    context: Callable[[], contextlib.AbstractContextManager] = contextlib.nullcontext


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
    eval_losses: dict[int, float]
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


def _next_batch(iterator, split: str, record: Callable | None = None, keep_all: bool = False) -> dict:
    try:
        batch = next(iterator)
    except StopIteration:
        raise RuntimeError(f"the {split} data iterator ran out of batches") from None
    if record is not None:
        record(batch)  # sees the whole batch (example_id included) before the model's keys are picked
    keys = device_keys(pack=is_packed(batch))  # the eval split is never packed
    missing = [k for k in keys if k not in batch]
    if missing:
        raise KeyError(f"{split} batch lacks {missing}; it has {sorted(batch)}")
    return dict(batch) if keep_all else {k: batch[k] for k in keys}


def _restore_newest_intact(manager, abstract_state: dict, train_iter, say, prefix: str) -> tuple[dict, int]:
    """Restore the newest checkpoint that restores; each one skipped is said with its reason.

    A checkpoint can be complete (renamed by Orbax) and still unreadable: a disk error, a file
    truncated or overwritten later. Raises CheckpointNotFoundError when none restores.
    """
    reasons, skipped = [], []
    for step in sorted(manager.all_steps(), reverse=True):
        try:
            restored = checkpointing.restore_checkpoint(manager, abstract_state, train_iter, step)
        except Exception as err:  # noqa: BLE001 - Orbax / TensorStore raise many types for broken files
            reason = " ".join(f"{type(err).__name__}: {err}".split())[:300]
            reasons.append(f"step {step}: {reason}")
            skipped.append(step)
            say(f"{prefix}warning: skipping checkpoint step {step} (it does not restore: {reason})")
            continue
        # The resumed run saves these steps again: move the broken ones aside (kept for inspection).
        if jax.process_index() == 0:
            for bad in skipped:
                say(f"{prefix}moved the broken checkpoint to {checkpointing.set_aside(manager, bad)}")
        if skipped and jax.process_count() > 1:
            multihost_utils.sync_global_devices("set aside broken checkpoints")
            manager.reload()
        return restored
    raise checkpointing.CheckpointNotFoundError(
        f"--resume: no checkpoint in {manager.directory} restores ({'; '.join(reasons)})"
    )


def _say(line: str) -> None:
    """A log line on stdout that does not break a tqdm bar; every process prints its own."""
    tqdm.tqdm.write(line)


def _any_process(flag: bool) -> bool:
    """True on every process if it is True on any (a preemption signal may reach only some hosts)."""
    if jax.process_count() == 1:
        return flag
    return bool(np.any(multihost_utils.process_allgather(np.asarray(flag, np.int32))))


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
        first_batch = None
        if not resume or not os.path.isdir(workdir):
            first_batch = _next_batch(train_iter, "train", keep_all=True)
        if writer:
            os.makedirs(workdir, exist_ok=True)
        # One run per workdir: process 0 holds the lock for all processes (they share the workdir).
        with WorkdirLock(workdir, warn=say) if writer else contextlib.nullcontext():
            options = _RunOptions(resume, stop, progress, tensorboard, say, model_factory, dataset_factory)
            return _train_in_workdir(cfg, workdir, mesh, train_iter, first_batch, options)
    finally:
        _close_iterator(train_iter)  # after the manager closed (its async saves read the iterator)


class _RunOptions(NamedTuple):
    """The caller's choices :func:`run_training` hands on to the locked part of the run."""

    resume: bool
    stop: StopRequest
    progress: bool
    tensorboard: bool
    say: Callable[[str], None]
    model_factory: Callable
    dataset_factory: Callable


def _train_in_workdir(
    cfg: Config, workdir: str, mesh, train_iter, first_batch, options: _RunOptions
) -> TrainSummary:
    """The body of :func:`run_training`, run while the workdir lock is held; ``first_batch``: the
    train batch already drawn (on a fresh run), used as step 1's."""
    resume, stop, progress, tensorboard, say, model_factory, dataset_factory = options
    writer = jax.process_index() == 0
    checkpoint_dir = cfg.checkpoint.dir or os.path.join(workdir, "checkpoints")
    manager = checkpointing.make_checkpoint_manager(checkpoint_dir, cfg.checkpoint)
    latest = manager.latest_step()
    if latest is not None and not resume:
        manager.close()
        raise ConfigError(
            f"{workdir} already has checkpoints (newest: step {latest}); pass --resume to continue it "
            f"or choose another --workdir"
        )
    if writer:
        dump_config(cfg, os.path.join(workdir, "config.yaml"))

    parts = model_factory(cfg.model, mesh)
    optimizer = make_optimizer(cfg.train)
    schedule = make_lr_schedule(cfg.train)
    data_sharding = batch_sharding(mesh)
    rep = replicated(mesh)
    prefix = "" if writer else f"[process {jax.process_index()}] "

    with contextlib.ExitStack() as stack:
        stack.enter_context(jax.set_mesh(mesh))
        stack.enter_context(parts.context())
        stack.callback(manager.close)
        ids_log = ExampleIdLog(workdir, jax.process_index()) if cfg.train.record_example_ids else None
        if ids_log is not None:
            stack.callback(ids_log.close)

        init_state_fn = make_init_state(parts.init, optimizer, cfg.data.window, cfg.data.num_points)
        state, shardings, abstract_state = init_sharded_state(
            init_state_fn, parts.param_shardings, optimizer, mesh, cfg.train.seed
        )
        start_step = 0
        if resume and latest is not None:
            del state  # free the fresh init before restoring into the same shardings
            state, start_step = _restore_newest_intact(manager, abstract_state, train_iter, say, prefix)
            first_batch = None  # drawn before the restore: the restored iterator position replaces it
            say(f"{prefix}resumed from {manager.directory} at step {start_step}")
        elif resume:
            say(f"{prefix}--resume: no checkpoint in {manager.directory} yet, starting at step 0")
        log = MetricsLog(
            workdir, enabled=writer, tensorboard=tensorboard, resumed_at=start_step if resume else None
        )
        stack.callback(log.close)
        if start_step == 0 and cfg.train.init_from:
            try:
                source = str(checkpointing.params_state_dir(cfg.train.init_from).parent)
                state["params"] = checkpointing.load_params(source, abstract_state["params"])
            except (
                checkpointing.CheckpointNotFoundError,
                checkpointing.CheckpointMismatchError,
                checkpointing.CheckpointUnreadableError,
            ) as err:
                raise type(err)(f"train.init_from: {err}") from None
            say(f"{prefix}initialized params from {source} (train.init_from: {cfg.train.init_from})")

        train_step = jit_train_step(parts.apply, optimizer, schedule, cfg.train.grad_accum, mesh, shardings)
        eval_step = jax.jit(
            make_eval_step(parts.apply), in_shardings=(shardings["params"], data_sharding), out_shardings=rep
        )

        def run_eval(step: int) -> float:
            eval_iter = dataset_factory(cfg, "eval")
            loss_sum = count = 0.0
            try:
                for _ in range(cfg.train.eval_batches):
                    try:
                        batch = global_batch(_next_batch(eval_iter, "eval"), data_sharding)
                    except RuntimeError:
                        break  # a small held-out split: evaluate what there is
                    s, c = jax.device_get(eval_step(state["params"], batch))
                    loss_sum, count = loss_sum + float(s), count + float(c)
            finally:
                _close_iterator(eval_iter)  # stops its prefetch thread and worker processes
            return loss_sum / max(count, 1.0)

        total = cfg.train.steps
        summary = TrainSummary(start_step, start_step, None, {}, {}, start_step if start_step else None)
        bar = make_progress_bar(total, start_step, enabled=progress and writer)
        stack.callback(bar.close)
        compiled = None
        interval_start, interval_steps, interval_losses = time.perf_counter(), 0, []
        step = start_step
        while step < total:
            record = functools.partial(ids_log.write, step + 1) if ids_log is not None else None
            if first_batch is not None:  # drawn whole (example_id included) before the workdir existed
                source, first_batch = iter([first_batch]), None
            else:
                source = train_iter
            batch = global_batch(_next_batch(source, "train", record), data_sharding)
            if compiled is None:
                t0 = time.perf_counter()
                compiled = train_step.lower(state, batch).compile()
                say(f"{prefix}compiled the train step in {time.perf_counter() - t0:.1f} s")
                interval_start = time.perf_counter()
            state, metrics = compiled(state, batch)
            metrics = jax.device_get(metrics)
            if not metrics["finite"]:
                manager.wait_until_finished()
                last_good = manager.latest_step()
                where = (
                    f"The last good checkpoint is step {last_good} in {manager.directory}"
                    if last_good is not None
                    else "No checkpoint had been saved yet"
                )
                raise TrainingDiverged(
                    f"step {step + 1}: loss={float(metrics['loss'])} grad_norm={float(metrics['grad_norm'])} "
                    f"is not finite; stopped without saving. {where}"
                )
            step += 1
            loss = float(metrics["loss"])
            summary.losses[step] = loss
            summary.final_step = step
            interval_steps += 1
            interval_losses.append(loss)
            bar.update(1)

            if step % cfg.train.log_every == 0 or step == total or step == start_step + 1:
                elapsed = time.perf_counter() - interval_start
                tokens = interval_steps * batch["inputs"].size
                record = {
                    "step": step,
                    "loss": loss,
                    "loss_mean": float(np.mean(interval_losses)),
                    "grad_norm": float(metrics["grad_norm"]),
                    "lr": float(metrics["lr"]),
                    "tokens_per_s": tokens / max(elapsed, 1e-9),
                    "target_tokens": float(metrics["tokens"]),
                    "step_time_s": elapsed / interval_steps,
                }
                log.write(record)
                bar.set_postfix(loss=f"{loss:.4f}", tok_s=f"{record['tokens_per_s']:.0f}")
                say(
                    f"{prefix}step {step}/{total} loss {loss:.6f} grad_norm {record['grad_norm']:.4f} "
                    f"lr {record['lr']:.3g} tokens/s {record['tokens_per_s']:.0f}"
                )
                interval_start, interval_steps, interval_losses = time.perf_counter(), 0, []

            paused = False
            if cfg.train.eval_every and (step % cfg.train.eval_every == 0 or step == total):
                eval_loss = run_eval(step)
                summary.eval_losses[step] = eval_loss
                log.write({"step": step, "eval_loss": eval_loss})
                say(f"{prefix}step {step} eval_loss {eval_loss:.6f}")
                paused = True

            stopping = _any_process(stop.requested)
            periodic = cfg.checkpoint.every and step % cfg.checkpoint.every == 0
            if periodic or step == total or stopping:
                checkpointing.save_checkpoint(manager, step, state, train_iter)
                summary.last_checkpoint = step
                paused = True
            if stopping:
                summary.stopped_by = stop.signal_name or "another process"
                say(f"{prefix}stopped by {summary.stopped_by} after step {step}; checkpoint saved")
                break
            if paused:  # eval and checkpoint time are not training throughput
                interval_start = time.perf_counter()
        manager.wait_until_finished()
    return summary
