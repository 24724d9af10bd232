"""What a run adds to the standard hooks to show what it costs: MFU / goodput logging and a profile.

``loop._train_with_standard_hooks`` calls :func:`with_goodput` (``train.log_mfu_goodput``) and
:func:`profile_hook` (``train.profile_steps``); the hooks themselves are in ``training.goodput``,
``training.throughput`` and ``training.profiling``.
"""

from __future__ import annotations

import os

import jax

from sato_jax.training.device_peaks import peak_per_device
from sato_jax.training.goodput import GoodputHook, GoodputLedger, GoodputRecordHook, TimedHook
from sato_jax.training.hooks import CheckpointHook, EvalHook, Hook, LogHook
from sato_jax.training.profiling import ProfileHook
from sato_jax.training.setup import TrainContext
from sato_jax.training.throughput import ThroughputFields, step_counts_loop_bodies_once

GOODPUT_PARTS = {EvalHook: "eval", CheckpointHook: "checkpoint"}  # hooks whose run time is their part


def with_goodput(
    ctx: TrainContext, hooks: list[Hook], logs: LogHook, run_start: float, first_batch_wait_s: float
) -> list[Hook]:
    """``hooks`` with goodput accounting: the loop's step times first, the eval and checkpoint hooks
    timed, the accounts' record and summary last; ``logs``' records get utilisation and goodput.

    ``run_start``: ``time.perf_counter()`` when the run began; ``first_batch_wait_s``: drawing a
    fresh run's first batch before the loop (data wait).
    """
    ledger = GoodputLedger(run_start, ctx.previous_session)
    ledger.add("data_wait", first_batch_wait_s)
    if ctx.previous_session is not None:
        ctx.say(
            f"goodput: {ctx.previous_session.lost_to_restart_s:.1f} s lost to restarts so far "
            f"(the interrupted run's time after step {ctx.start_step}, redone now)"
        )
    logs.fields = [*logs.fields, throughput_fields(ctx), lambda info, record: ledger.record_fields()]
    timed = [TimedHook(h, ledger, GOODPUT_PARTS[type(h)]) if type(h) in GOODPUT_PARTS else h for h in hooks]
    record = GoodputRecordHook(ledger, ctx.metrics_log, ctx.say, ctx.cfg.checkpoint.every, logs)
    return [GoodputHook(ledger), *timed, record]  # the record after the checkpoint: it holds the save


def throughput_fields(ctx: TrainContext) -> ThroughputFields:
    """The utilisation fields of this run: its model FLOPs per step, the device peak, the mesh's size.
    Says the FLOPs and the peak (and where the peak comes from) in one line."""
    from sato_jax.model.flops import model_flops_per_step

    cfg, mesh = ctx.cfg, ctx.data_sharding.mesh
    device = mesh.devices.flat[0]
    peak = peak_per_device(device.device_kind, device.platform, jax.local_device_count())
    flops = model_flops_per_step(cfg, cfg.train.batch_size)
    rate = (
        f"{peak.flops_per_s / 1e12:.3g} TFLOP/s per device ({peak.source})"
        if peak.flops_per_s
        else peak.source
    )
    ctx.say(f"mfu: {flops / 1e9:.3g} GFLOP model FLOPs per step over {mesh.size} devices; peak {rate}")
    loops_once = step_counts_loop_bodies_once(cfg)
    if loops_once:
        ctx.say(
            "hfu: not logged (model.scan_layers or train.grad_accum > 1: XLA's cost analysis counts "
            "each loop body once)"
        )
    return ThroughputFields(flops, peak, mesh.size, compiled_counts_loops_once=loops_once)


def profile_hook(ctx: TrainContext) -> ProfileHook:
    """The trace of ``train.profile_steps`` into ``WORKDIR/profile/``: process 0, or every process
    with ``train.profile_all_processes``."""
    first, last = ctx.cfg.train.profile_range()
    enabled = ctx.cfg.train.profile_all_processes or jax.process_index() == 0
    return ProfileHook(first, last, os.path.join(ctx.workdir, "profile"), ctx.start_step, ctx.say, enabled)
