"""What Orbax / TensorStore print around a checkpoint read, kept out of the CLIs' output.

They speak through absl and Python logging (warnings about optional metadata files) and, after a
failed read, through two kinds of leftovers: callbacks that TensorStore's threads post into an
asyncio loop Orbax has already closed (``RuntimeError: Event loop is closed``, one traceback each —
a truncated checkpoint gave ~1,400 lines of them on a resume), and sibling read tasks whose error
nobody retrieved (asyncio's "Task / Future exception was never retrieved", logged whenever the
object is collected, often long after the read). The failure itself reaches the caller as an
exception, which the CLIs turn into one error line or one skip warning.
"""

from __future__ import annotations

import contextlib
import logging
import sys

NOISY_LOGGERS = ("absl", "orbax", "asyncio", "tensorstore")


def _closed_loop_callback(unraisable) -> bool:
    err = unraisable.exc_value
    return isinstance(err, RuntimeError) and "Event loop is closed" in str(err)


def _drop_closed_loop_callbacks(previous):
    def hook(unraisable):
        if not _closed_loop_callback(unraisable):
            previous(unraisable)

    hook.drops_closed_loop_callbacks = True
    hook.wraps = previous
    return hook


UNRETRIEVED = ("Task exception was never retrieved", "Future exception was never retrieved")


class DropUnretrievedTensorStoreErrors(logging.Filter):
    """Drops asyncio's "Task / Future exception was never retrieved" records whose exception is a
    TensorStore read error (a ``ValueError`` carrying a ``tensorstore_spec``); any other
    unretrieved exception is still logged."""

    def filter(self, record: logging.LogRecord) -> bool:
        if not str(record.msg).startswith(UNRETRIEVED):
            return True
        err = record.exc_info[1] if record.exc_info else None
        return not (isinstance(err, ValueError) and "tensorstore_spec" in str(err))


def drop_failed_read_leftovers() -> None:
    """For the rest of the process: closed-loop callbacks and unretrieved TensorStore errors are
    dropped (installed once however often this is called; everything else passes through)."""
    asyncio_logger = logging.getLogger("asyncio")
    if not any(isinstance(f, DropUnretrievedTensorStoreErrors) for f in asyncio_logger.filters):
        asyncio_logger.addFilter(DropUnretrievedTensorStoreErrors())
    if not getattr(sys.unraisablehook, "drops_closed_loop_callbacks", False):
        sys.unraisablehook = _drop_closed_loop_callbacks(sys.unraisablehook)


@contextlib.contextmanager
def quiet_checkpoint_io():
    """While inside: only errors are logged by absl and the Orbax / TensorStore / asyncio loggers;
    and :func:`drop_failed_read_leftovers` for the rest of the process (the leftovers of a failed
    read can arrive after the read has returned)."""
    from absl import logging as absl_logging

    verbosity = absl_logging.get_verbosity()
    loggers = [logging.getLogger(name) for name in NOISY_LOGGERS]
    levels = [lg.level for lg in loggers]
    absl_logging.set_verbosity(absl_logging.ERROR)
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    drop_failed_read_leftovers()
    try:
        yield
    finally:
        absl_logging.set_verbosity(verbosity)
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)
