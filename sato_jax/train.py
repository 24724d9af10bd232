"""``python -m sato_jax.train --config configs/X.yaml [--set key=value ...] [--workdir DIR] [--resume]``.

Trains the SATO model on one CPU, on forced host devices, on several processes over loopback,
on a TPU pod slice or on a GPU cluster, unchanged (SPEC §5). Writes to the workdir:
``config.yaml`` (resolved config), ``metrics.jsonl`` (one object per logged step: step, loss,
tokens_per_s, mfu, goodput, ...; eval records: step, eval_loss), ``tensorboard/``, ``checkpoints/``
and, with ``--profile-steps A:B``, ``profile/`` (a jax.profiler trace of those steps).

Exit status: 0 done (or stopped by SIGTERM/SIGINT after saving), 2 bad config or arguments (or
data that cannot feed training — a missing data.path, no mesh in it, an empty split, every mesh
rejected — found before the workdir is created; or the workdir is locked by another run, or no
checkpoint restores),
3 training diverged (NaN/Inf; the last good checkpoint is kept).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.config_files import add_config_arguments


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m sato_jax.train",
        description="Train SATO (Strips as Tokens) from a YAML config.",
        epilog="Writes WORKDIR/config.yaml (resolved config), metrics.jsonl (one JSON object per logged step), "
        "tensorboard/ and checkpoints/. SIGTERM/SIGINT save a checkpoint and stop; rerun with --resume. "
        "Exit status: 0 done or stopped cleanly, 2 bad config/arguments, 3 training diverged (NaN/Inf).",
    )
    add_config_arguments(parser, config_help="YAML config file (e.g. configs/tiny.yaml)")
    parser.add_argument("--workdir", default=None, help="output directory (default: runs/<config name>)")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue from the newest complete checkpoint in the workdir (start at step 0 if there is none)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (log lines only)")
    parser.add_argument("--no-tensorboard", action="store_true", help="do not write TensorBoard events")
    parser.add_argument(
        "--profile-steps",
        metavar="A:B",
        default=None,
        help="write a jax.profiler trace of steps A to B (inclusive) to WORKDIR/profile/ (process 0; "
        "= --set train.profile_steps='A:B')",
    )
    dist = parser.add_argument_group("multi-process (one process per host or per GPU)")
    dist.add_argument(
        "--distributed",
        choices=("auto", "on", "off"),
        default="auto",
        help="call jax.distributed.initialize: auto = when a coordinator address is given; on = always "
        "(address auto-detected on TPU pods / SLURM when not given); off = single process (default: auto)",
    )
    dist.add_argument(
        "--coordinator-address",
        default=None,
        help="host:port of process 0 (env SATO_COORDINATOR_ADDRESS)",
    )
    dist.add_argument(
        "--num-processes", type=int, default=None, help="number of processes (env SATO_NUM_PROCESSES)"
    )
    dist.add_argument(
        "--process-id", type=int, default=None, help="this process's index (env SATO_PROCESS_ID)"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    # Before anything touches a JAX backend.
    from sato_jax.training.distributed import initialize_distributed

    try:
        initialize_distributed(
            args.distributed, args.coordinator_address, args.num_processes, args.process_id
        )
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    import jax

    # One line from every process (stdout: stderr stays for errors), e.g. "process 1 of 2".
    print(f"process {jax.process_index()} of {jax.process_count()}", flush=True)

    from sato_jax.config import ConfigError, load_config
    from sato_jax.data.sources import DataError
    from sato_jax.training.checkpointing import (
        CheckpointMismatchError,
        CheckpointNotFoundError,
        CheckpointUnreadableError,
    )
    from sato_jax.training.loop import TrainingDiverged, run_training
    from sato_jax.training.preemption import StopRequest
    from sato_jax.training.workdir_lock import WorkdirLockedError

    overrides = list(args.overrides)
    if args.profile_steps is not None:  # quoted: YAML would read an unquoted 20:25 as the number 1225
        overrides.append(f"train.profile_steps={json.dumps(args.profile_steps)}")
    try:
        cfg = load_config(args.config, overrides)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    workdir = args.workdir or os.path.join("runs", cfg.name)
    from sato_jax.training.device_peaks import given_cpu_peak

    try:
        given_cpu_peak()  # a bad $SATO_CPU_PEAK_FLOPS is said now, not at the first step's MFU
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    from sato_jax.mesh import output_path_problem

    problem = output_path_problem(workdir, directory=True)
    if problem:
        print(f"error: --workdir {workdir}: {problem}", file=sys.stderr)
        return 2
    if not os.path.exists(workdir):  # a fresh run: a bad train.init_from is said before its workdir exists
        from sato_jax.training.setup import init_from_problem

        problem = init_from_problem(cfg)
        if problem:
            print(f"error: {problem}", file=sys.stderr)
            return 2
    from sato_jax.training.compilation_cache import use_compilation_cache

    cache_dir = use_compilation_cache(cfg.train, workdir)  # before anything compiles
    if cache_dir and jax.process_index() == 0:
        print(f"compilation cache: {cache_dir}", flush=True)
    try:
        with StopRequest() as stop:
            summary = run_training(
                cfg,
                workdir,
                resume=args.resume,
                stop=stop,
                progress=not args.no_progress,
                tensorboard=not args.no_tensorboard,
            )
    except (
        ConfigError,
        DataError,
        CheckpointNotFoundError,
        CheckpointMismatchError,
        CheckpointUnreadableError,
        WorkdirLockedError,
    ) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except TrainingDiverged as err:
        print(f"error: training diverged: {err}", file=sys.stderr)
        return 3
    last = summary.losses.get(summary.final_step)
    loss_text = f", loss {last:.6f}" if last is not None else ""
    print(f"done: step {summary.final_step}/{cfg.train.steps}{loss_text}; workdir {os.path.abspath(workdir)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
