"""Everything a training run does before its first step (MaxText-style ``setup_train_loop``).

:func:`setup_train_loop` builds, while the workdir lock is held, the checkpoint manager, config.yaml,
the model, optimizer and shardings, the train state (fresh; restored from the newest checkpoint
that restores, falling back to older ones; or with ``train.init_from``'s params), the metrics log,
the progress bar and the jitted steps, and yields them as a :class:`TrainContext` with the train
state for :func:`sato_jax.training.loop.train_loop`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Callable, Iterator
from typing import Any

import jax
import tqdm
from jax.experimental import multihost_utils

from sato_jax.config import Config, ConfigError, dump_config
from sato_jax.training import checkpointing
from sato_jax.training.checkpoint_noise import quiet_checkpoint_io
from sato_jax.training.example_ids import ExampleIdLog
from sato_jax.training.goodput import PreviousSession, previous_session
from sato_jax.training.metrics_log import MetricsLog, make_progress_bar
from sato_jax.training.optimizer import make_lr_schedule, make_optimizer
from sato_jax.training.sharding import batch_sharding, init_sharded_state, replicated
from sato_jax.training.train_step import jit_train_step, make_eval_step, make_init_state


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


@dataclasses.dataclass(frozen=True)
class TrainContext:
    """What :func:`setup_train_loop` builds for ``loop.train_loop`` and the hooks; fixed for the run.

    ``train_step``: the jitted ``(state, batch) -> (state, metrics)`` (compiled at the first batch);
    ``eval_step``: jitted ``(params, batch) -> (loss sum, target count)``; ``data_sharding``: the
    global batch's NamedSharding; ``manager``: the Orbax checkpoint manager; ``train_iter``: the
    train data iterator (its position is saved with each checkpoint); ``ids_log``: the example-id
    log (``train.record_example_ids``) or None; ``say``: a stdout line, prefixed with the process
    on processes other than 0; ``start_step``: the step this call starts after; ``restored``:
    whether it was restored from a checkpoint; ``workdir``: the run's (absolute) directory;
    ``previous_session``: the goodput accounts the interrupted run left at ``start_step``
    (process 0 of a resumed run whose records hold them; else None).
    """

    cfg: Config
    train_step: Callable
    eval_step: Callable
    data_sharding: jax.sharding.NamedSharding
    manager: Any
    train_iter: Any
    dataset_factory: Callable[[Config, str], Any]
    metrics_log: MetricsLog
    ids_log: ExampleIdLog | None
    bar: tqdm.tqdm
    say: Callable[[str], None]
    start_step: int
    restored: bool
    workdir: str = ""
    previous_session: PreviousSession | None = None


@contextlib.contextmanager
def setup_train_loop(
    cfg: Config,
    workdir: str,
    mesh: jax.sharding.Mesh,
    train_iter,
    *,
    resume: bool,
    progress: bool,
    tensorboard: bool,
    say: Callable[[str], None],
    model_factory: Callable[[Any, jax.sharding.Mesh], ModelParts],
    dataset_factory: Callable[[Config, str], Any],
) -> Iterator[tuple[TrainContext, dict]]:
    """Everything before the first step, while the workdir lock is held; yields ``(context, state)``.

    The checkpoint manager (an existing checkpoint without ``resume`` is a ConfigError),
    config.yaml, the model, optimizer and shardings, the train state (fresh, restored from the
    newest checkpoint that restores, or with ``train.init_from``'s params), the metrics log and
    the jitted steps. The mesh and the model's context stay entered, and the manager and logs
    open, until the ``with`` block ends.
    """
    writer = jax.process_index() == 0
    prefix = "" if writer else f"[process {jax.process_index()}] "
    say = _prefixed(say, prefix)
    checkpoint_dir = cfg.checkpoint.dir or os.path.join(workdir, "checkpoints")
    manager = checkpointing.make_checkpoint_manager(checkpoint_dir, cfg.checkpoint)
    latest = manager.latest_step()
    if latest is not None and not resume:
        manager.close()
        raise ConfigError(
            f"{workdir} already has checkpoints (newest: step {latest}); pass --resume to continue it "
            f"or choose another --workdir"
        )
    parts = model_factory(cfg.model, mesh)
    optimizer = make_optimizer(cfg.train)
    data_sharding = batch_sharding(mesh)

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
        restored = resume and latest is not None
        if restored:
            with quiet_checkpoint_io():  # Orbax's notes on optional metadata files
                problem = checkpointing.params_mismatch(manager, latest, abstract_state["params"], cfg.model)
            if problem:
                raise ConfigError(
                    f"--resume: the checkpoint of step {latest} in {manager.directory} holds another model "
                    f"than this config's ({problem}); {os.path.join(workdir, 'config.yaml')} is left as it "
                    f"was: resume with --config {os.path.join(workdir, 'config.yaml')}, or start a new --workdir"
                )
            del state  # free the fresh init before restoring into the same shardings
            state, start_step = _restore_newest_intact(manager, abstract_state, train_iter, say, cfg.model)
            say(f"resumed from {manager.directory} at step {start_step}")
        elif resume:
            say(f"--resume: no checkpoint in {manager.directory} yet, starting at step 0")
        metrics_path = os.path.join(workdir, "metrics.jsonl")
        # Read before the log drops the records past the checkpoint (the time lost to the restart).
        previous = previous_session(metrics_path, start_step) if restored and writer else None
        metrics_log = MetricsLog(
            workdir, enabled=writer, tensorboard=tensorboard, resumed_at=start_step if resume else None
        )
        stack.callback(metrics_log.close)
        if start_step == 0 and cfg.train.init_from:
            state["params"] = _init_from(cfg.train.init_from, abstract_state["params"], say, cfg.model)
        if writer:  # only once the state is there: a refused --resume leaves the run's config.yaml as it was
            dump_config(cfg, os.path.join(workdir, "config.yaml"))

        train_step = jit_train_step(
            parts.apply, optimizer, make_lr_schedule(cfg.train), cfg.train.grad_accum, mesh, shardings
        )
        eval_step = jax.jit(
            make_eval_step(parts.apply),
            in_shardings=(shardings["params"], data_sharding),
            out_shardings=replicated(mesh),
        )
        bar = make_progress_bar(cfg.train.steps, start_step, enabled=progress and writer)
        stack.callback(bar.close)
        context = TrainContext(
            cfg=cfg,
            train_step=train_step,
            eval_step=eval_step,
            data_sharding=data_sharding,
            manager=manager,
            train_iter=train_iter,
            dataset_factory=dataset_factory,
            metrics_log=metrics_log,
            ids_log=ids_log,
            bar=bar,
            say=say,
            start_step=start_step,
            restored=restored,
            workdir=workdir,
            previous_session=previous,
        )
        yield context, state


def init_from_problem(cfg: Config) -> str | None:
    """Why ``train.init_from`` cannot initialise this config's model — no checkpoint there, or its
    params of other names or shapes (read from the metadata only) — as one line; None when it can
    (or when it is not set). ``sato_jax.train`` asks before a fresh run makes its workdir."""
    if not cfg.train.init_from:
        return None
    from sato_jax.model import param_shapes

    try:
        state_dir = checkpointing.params_state_dir(cfg.train.init_from)
    except checkpointing.CheckpointNotFoundError as err:
        return f"train.init_from: {err}"
    with quiet_checkpoint_io():
        problem = checkpointing.stored_params_mismatch(state_dir, param_shapes(cfg.model), cfg.model)
    return f"train.init_from: {state_dir.parent}: {problem}" if problem else None


def _init_from(path: str, abstract_params, say: Callable[[str], None], model_cfg=None):
    """``train.init_from``'s params (a workdir or checkpoint directory), placed like ``abstract_params``
    (converted when the source was trained in the other ``model.scan_layers`` layout)."""
    try:
        source = str(checkpointing.params_state_dir(path).parent)
        with quiet_checkpoint_io():
            params = checkpointing.load_params(source, abstract_params, model_cfg)
    except (
        checkpointing.CheckpointNotFoundError,
        checkpointing.CheckpointMismatchError,
        checkpointing.CheckpointUnreadableError,
    ) as err:
        raise type(err)(f"train.init_from: {err}") from None
    say(f"initialized params from {source} (train.init_from: {path})")
    return params


def _restore_newest_intact(
    manager, abstract_state: dict, train_iter, say: Callable[[str], None], model_cfg=None
) -> tuple[dict, int]:
    """Restore the newest checkpoint that restores; each one skipped is said with its reason.

    A checkpoint can be complete (renamed by Orbax) and still unreadable: a disk error, a file
    truncated or overwritten later. Raises CheckpointNotFoundError when none restores.
    """
    reasons, skipped = [], []
    for step in sorted(manager.all_steps(), reverse=True):
        try:
            with quiet_checkpoint_io():  # a broken step is one warning line, not Orbax's leftovers
                restored = checkpointing.restore_checkpoint(
                    manager, abstract_state, train_iter, step, model_cfg
                )
        except Exception as err:  # noqa: BLE001 - Orbax / TensorStore raise many types for broken files
            reason = " ".join(f"{type(err).__name__}: {err}".split())[:300]
            reasons.append(f"step {step}: {reason}")
            skipped.append(step)
            say(f"warning: skipping checkpoint step {step} (it does not restore: {reason})")
            continue
        # The resumed run saves these steps again: move the broken ones aside (kept for inspection).
        if jax.process_index() == 0:
            for bad in skipped:
                say(f"moved the broken checkpoint to {checkpointing.set_aside(manager, bad)}")
        if skipped and jax.process_count() > 1:
            multihost_utils.sync_global_devices("set aside broken checkpoints")
            manager.reload()
        return restored
    raise checkpointing.CheckpointNotFoundError(
        f"--resume: no checkpoint in {manager.directory} restores ({'; '.join(reasons)})"
    )


def _prefixed(say: Callable[[str], None], prefix: str) -> Callable[[str], None]:
    """``say`` with ``prefix`` before each line (``[process i] `` on processes other than 0)."""
    return say if not prefix else (lambda line: say(prefix + line))
