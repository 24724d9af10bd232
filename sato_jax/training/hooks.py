"""What the training loop does between steps, as hooks: logging, eval, preemption check, checkpoints.

Levanter-style: after each step, :func:`sato_jax.training.loop.train_loop` calls
:func:`run_hooks`, which runs, in list order, each hook whose ``due(info)`` is true, with the
:class:`StepInfo` of that step. A hook keeps what it accumulates on itself (the eval losses, the
last checkpoint's step); the train state (params, optimizer state, step) is ``info.state``, which
the loop passes in and gets back from each step; the data iterator's position lives in the
iterator, which the checkpoint hook saves with the state.

The standard hooks, in the order ``loop._train_with_standard_hooks`` lists them (it matters):

* :class:`LogHook`: the train record (metrics.jsonl, TensorBoard, stdout, progress bar) every
  ``train.log_every`` steps, at the first step and at the last;
* :class:`EvalHook`: the held-out loss every ``train.eval_every`` steps and at the last;
* :class:`PreemptionHook`: every step, a stop request (SIGTERM/SIGINT) on any process stops the run
  after this step on all of them;
* :class:`CheckpointHook`: every ``checkpoint.every`` steps, at the last, and when stopping (so it
  comes after the preemption check).

With ``train.log_mfu_goodput`` (default on, ``observe.with_goodput``) the list also holds
``goodput.GoodputHook`` (first), eval and checkpoints wrapped in ``goodput.TimedHook`` and
``goodput.GoodputRecordHook`` (after the checkpoints), and the LogHook's records get
``throughput.ThroughputFields`` and the goodput fields; with ``train.profile_steps`` a
``profiling.ProfileHook`` comes last.

Adding a hook:

1. Subclass :class:`Hook`: ``due(info)`` says whether it runs after this step (:func:`every` is
   "every N steps and at the last"); ``run(info)`` does the work and may return a reason to stop
   the run after this step. Keep what it needs across steps on the instance.
2. Set ``restarts_interval = True`` when its time must not count as training throughput (eval and
   checkpoints): the loop then starts the throughput interval (``info.interval_start``) again
   after it. ``close()`` releases what it holds; the loop calls it when the run ends, an error
   included.
3. A record goes through ``MetricsLog.write`` (one dict holding ``step``); a line through the
   ``say`` it is given (prefixed with the process on processes other than 0).
4. Build it in ``loop._train_with_standard_hooks`` and put it in the list handed to ``train_loop``
   at its place in the order above. Every process runs every hook: one that calls a collective must be due
   on all processes at once (decide from ``info``, never from host-local state).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import numpy as np
from jax.experimental import multihost_utils

from sato_jax.training import checkpointing
from sato_jax.training.metrics_log import MetricsLog
from sato_jax.training.preemption import StopRequest


@dataclasses.dataclass(frozen=True)
class StepInfo:
    """What a hook sees after a step.

    ``step``: steps done, this one included (1 after the first step of a fresh run);
    ``total``: ``train.steps``; ``state``: the train state after this step (device arrays);
    ``metrics``: this step's metrics on the host (``loss``, ``grad_norm``, ``lr``, ``tokens``,
    ``finite``: NumPy scalars); ``batch_tokens``: window tokens in this step's global batch
    (batch × window); ``losses``: step → loss of every step this call ran, this one included;
    ``interval_start``: ``time.perf_counter()`` when the current throughput interval began (after
    the compile, the last log, eval or checkpoint); ``stop_reason``: set by a hook earlier in the
    list that stops the run after this step (then every later hook sees it); ``times``: seconds the
    loop spent on this step by goodput part (``data_wait``: blocked in the data iterator's
    ``next``; ``compile``; ``step``: running it until its metrics are on the host);
    ``compiled``: the compiled train step the loop runs (its ``cost_analysis()``).
    """

    step: int
    total: int
    state: dict
    metrics: Mapping[str, Any]
    batch_tokens: int
    losses: Mapping[int, float]
    interval_start: float
    stop_reason: str | None = None
    times: Mapping[str, float] = dataclasses.field(default_factory=dict)
    compiled: Any = None


class Hook:
    """Work the loop does after a step when :meth:`due`; see the module docstring for how to add one."""

    restarts_interval = False  # True: its time is not training throughput (eval, checkpoints)

    def due(self, info: StepInfo) -> bool:
        return True

    def run(self, info: StepInfo) -> str | None:
        """Do the work; return a reason (e.g. the signal's name) to stop the run after this step."""
        raise NotImplementedError

    def close(self) -> None:
        """Release what the hook holds; called once when the run ends (normally or by an error)."""


def every(n: int, step: int, total: int) -> bool:
    """Due every ``n`` steps and at the last step (``n = 0``: only at the last)."""
    return (n > 0 and step % n == 0) or step == total


def run_hooks(hooks: Sequence[Hook], info: StepInfo) -> StepInfo:
    """Run the due hooks in order; returns ``info`` with the interval start and stop reason they left."""
    for hook in hooks:
        if not hook.due(info):
            continue
        reason = hook.run(info)
        if hook.restarts_interval:
            info = dataclasses.replace(info, interval_start=time.perf_counter())
        if reason is not None and info.stop_reason is None:
            info = dataclasses.replace(info, stop_reason=reason)
    return info


class LogHook(Hook):
    """The train record every ``log_every`` steps, at the first step of this call and at the last.

    One record: ``step``, ``loss`` (this step's), ``loss_mean`` (of the steps since the last
    record), ``grad_norm``, ``lr``, ``tokens_per_s`` (window tokens per second of the interval),
    ``target_tokens``, ``step_time_s``, then what each of ``fields`` adds (``fields(info, record)
    -> dict``: utilisation, goodput); written to metrics.jsonl / TensorBoard, said as one line
    and shown on the progress bar.
    """

    restarts_interval = True  # a record ends its interval

    def __init__(
        self,
        log: MetricsLog,
        bar,
        say: Callable[[str], None],
        log_every: int,
        start_step: int,
        fields: Sequence[Callable[[StepInfo, dict], Mapping[str, Any]]] = (),
    ):
        self.log, self.bar, self.say, self.log_every, self.fields = log, bar, say, log_every, fields
        self.first_step = start_step + 1
        self.last_logged = start_step  # the interval since the last record starts after this step

    def due(self, info: StepInfo) -> bool:
        return info.step % self.log_every == 0 or info.step == info.total or info.step == self.first_step

    def run(self, info: StepInfo) -> None:
        record = train_record(info, self.last_logged)
        for extra in self.fields:
            record.update(extra(info, record))
        self.last_logged = info.step
        self.log.write(record)
        self.bar.set_postfix(loss=f"{record['loss']:.4f}", tok_s=f"{record['tokens_per_s']:.0f}")
        mfu = f" mfu {100 * record['mfu']:.1f} %" if record.get("mfu") is not None else ""
        self.say(
            f"step {info.step}/{info.total} loss {record['loss']:.6f} grad_norm {record['grad_norm']:.4f} "
            f"lr {record['lr']:.3g} tokens/s {record['tokens_per_s']:.0f}{mfu}"
        )


def train_record(info: StepInfo, last_logged: int) -> dict:
    """The metrics.jsonl record of step ``info.step``, its interval the steps after ``last_logged``."""
    interval_steps = info.step - last_logged
    elapsed = time.perf_counter() - info.interval_start
    loss = float(info.metrics["loss"])
    return {
        "step": info.step,
        "loss": loss,
        "loss_mean": float(np.mean([info.losses[s] for s in range(last_logged + 1, info.step + 1)])),
        "grad_norm": float(info.metrics["grad_norm"]),
        "lr": float(info.metrics["lr"]),
        "tokens_per_s": interval_steps * info.batch_tokens / max(elapsed, 1e-9),
        "target_tokens": float(info.metrics["tokens"]),
        "step_time_s": elapsed / interval_steps,
    }


class EvalHook(Hook):
    """The held-out loss every ``eval_every`` steps and at the last (never when ``eval_every`` is 0).

    ``evaluate(params) -> float``: the mean loss over the eval batches. Keeps step → loss in ``losses``.
    """

    restarts_interval = True

    def __init__(self, evaluate: Callable[[Any], float | None], log: MetricsLog, say, eval_every: int):
        self.evaluate, self.log, self.say, self.eval_every = evaluate, log, say, eval_every
        self.losses: dict[int, float] = {}

    def due(self, info: StepInfo) -> bool:
        return self.eval_every > 0 and every(self.eval_every, info.step, info.total)

    def run(self, info: StepInfo) -> None:
        eval_loss = self.evaluate(info.state["params"])
        self.losses[info.step] = eval_loss
        self.log.write({"step": info.step, "eval_loss": eval_loss})
        if eval_loss is not None:
            self.say(f"step {info.step} eval_loss {eval_loss:.6f}")
        else:  # no eval target counted (loop.evaluate): null in the log, said here
            self.say(
                f"warning: step {info.step}: no eval loss: every held-out mesh was filtered out (data.filters)"
            )


class PreemptionHook(Hook):
    """Every step: a stop request on any process (a preemption signal may reach only some hosts)
    stops the run after this step on every process, its reason the signal's name."""

    def __init__(self, stop: StopRequest):
        self.stop = stop

    def run(self, info: StepInfo) -> str | None:
        if _any_process(self.stop.requested):
            return self.stop.signal_name or "another process"
        return None


class CheckpointHook(Hook):
    """Saves the state and the data iterator's position every ``every`` steps, at the last step and
    when the run stops. ``last_step``: the newest step saved (``initial``: the one resumed from)."""

    restarts_interval = True

    def __init__(self, manager, train_iter, say, every_steps: int, initial: int | None):
        self.manager, self.train_iter, self.say, self.every_steps = manager, train_iter, say, every_steps
        self.last_step = initial

    def due(self, info: StepInfo) -> bool:
        return every(self.every_steps, info.step, info.total) or info.stop_reason is not None

    def run(self, info: StepInfo) -> None:
        checkpointing.save_checkpoint(self.manager, info.step, info.state, self.train_iter)
        self.last_step = info.step
        if info.stop_reason is not None:
            self.say(f"stopped by {info.stop_reason} after step {info.step}; checkpoint saved")


def _any_process(flag: bool) -> bool:
    """True on every process if it is True on any."""
    if jax.process_count() == 1:
        return flag
    return bool(np.any(multihost_utils.process_allgather(np.asarray(flag, np.int32))))
