"""Multi-process start-up: ``jax.distributed.initialize`` when launched that way."""

from __future__ import annotations

import os

import jax

COORDINATOR_ENV = "SATO_COORDINATOR_ADDRESS"  # host:port of process 0
NUM_PROCESSES_ENV = "SATO_NUM_PROCESSES"
PROCESS_ID_ENV = "SATO_PROCESS_ID"


def initialize_distributed(
    mode: str = "auto",
    coordinator_address: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
) -> bool:
    """Join a multi-process JAX job. Must run before any other JAX call. Returns True if it did.

    ``mode``: ``off`` (single process), ``on`` (always; with no address JAX auto-detects the
    cluster: TPU pod slice, SLURM, Open MPI), ``auto`` (only when a coordinator address is given
    by flag or ``SATO_COORDINATOR_ADDRESS``). Explicit values win over the ``SATO_*`` env variables.
    On CPU the cross-process collectives use gloo.
    """
    if mode not in ("auto", "on", "off"):
        raise ValueError(f"--distributed must be auto, on or off, got {mode!r}")
    explicit = [flag for flag, value in (("--coordinator-address", coordinator_address),
                ("--num-processes", num_processes), ("--process-id", process_id)) if value is not None]  # fmt: skip
    if mode == "off" and explicit:  # a flag given beside off would be ignored; the SATO_* variables may be
        raise ValueError(f"--distributed off runs one process: drop {', '.join(explicit)} (or use auto / on)")
    coordinator_address = coordinator_address or os.environ.get(COORDINATOR_ENV) or None
    if num_processes is None and os.environ.get(NUM_PROCESSES_ENV):
        num_processes = int(os.environ[NUM_PROCESSES_ENV])
    if process_id is None and os.environ.get(PROCESS_ID_ENV):
        process_id = int(os.environ[PROCESS_ID_ENV])
    if mode == "off" or (mode == "auto" and coordinator_address is None):
        return False
    if coordinator_address is not None and (num_processes is None or process_id is None):
        missing = [flag for flag, value in (("--num-processes", num_processes), ("--process-id", process_id))
                   if value is None]  # fmt: skip
        raise ValueError(
            f"a coordinator address ({coordinator_address}) needs --num-processes and --process-id "
            f"(or {NUM_PROCESSES_ENV} and {PROCESS_ID_ENV}); missing: {', '.join(missing)}"
        )
    if num_processes is not None and num_processes < 1:
        raise ValueError(f"--num-processes must be >= 1, got {num_processes}")
    if process_id is not None and num_processes is not None and not 0 <= process_id < num_processes:
        raise ValueError(f"--process-id must be in [0, {num_processes}), got {process_id}")
    platforms = os.environ.get("JAX_PLATFORMS", "") or (jax.config.jax_platforms or "")
    if platforms.split(",")[0] in ("cpu", ""):
        # CPU collectives across processes need an implementation; harmless if devices are GPU/TPU.
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator_address=coordinator_address, num_processes=num_processes, process_id=process_id
    )
    return True
