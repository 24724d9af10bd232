"""Orbax / TensorStore's leftovers after a failed checkpoint read are dropped; nothing else is."""

from __future__ import annotations

import asyncio
import gc
import logging
import sys
import types

import pytest

from sato_jax.training.checkpoint_noise import DropUnretrievedTensorStoreErrors, quiet_checkpoint_io

TENSORSTORE_ERROR = "OUT_OF_RANGE: Error reading [tensorstore_spec='{}']"


def _leave_a_task_error_unretrieved(err: Exception) -> None:
    """A task that fails with ``err`` and a future given ``err``, both dropped unretrieved: asyncio
    logs each when collected ("Task / Future exception was never retrieved")."""

    async def fail():
        raise err

    loop = asyncio.new_event_loop()
    task = loop.create_task(fail())
    future = loop.create_future()
    future.set_exception(err)
    loop.run_until_complete(asyncio.sleep(0))  # the task runs and fails; nobody awaits either
    loop.close()
    del task, future
    gc.collect()


@pytest.fixture
def process_hooks():
    """The asyncio logger's filters and sys.unraisablehook, restored after the test; a recording
    hook in place of pytest's while it runs."""
    asyncio_logger = logging.getLogger("asyncio")
    hook_before, filters_before = sys.unraisablehook, list(asyncio_logger.filters)
    asyncio_logger.filters[:] = [
        f for f in filters_before if not isinstance(f, DropUnretrievedTensorStoreErrors)
    ]
    passed_on = []
    sys.unraisablehook = passed_on.append
    try:
        yield asyncio_logger, passed_on
    finally:
        sys.unraisablehook = hook_before
        asyncio_logger.filters[:] = filters_before


def test_unretrieved_tensorstore_errors_are_dropped_during_and_after_and_others_still_logged(
    process_hooks, caplog
):
    asyncio_logger, _ = process_hooks
    with quiet_checkpoint_io():
        _leave_a_task_error_unretrieved(ValueError(TENSORSTORE_ERROR))
    with quiet_checkpoint_io():
        pass
    _leave_a_task_error_unretrieved(ValueError(TENSORSTORE_ERROR))  # after the read returned, too
    assert not [r for r in caplog.records if "never retrieved" in r.getMessage()]
    _leave_a_task_error_unretrieved(KeyError("some other bug"))
    kept = [r for r in caplog.records if "never retrieved" in r.getMessage()]
    assert sorted(r.getMessage().split()[0] for r in kept) == ["Future", "Task"]
    assert all(isinstance(r.exc_info[1], KeyError) for r in kept)
    ours = [f for f in asyncio_logger.filters if isinstance(f, DropUnretrievedTensorStoreErrors)]
    assert len(ours) == 1  # installed once, however often entered


def test_closed_loop_callbacks_are_dropped_and_other_unraisables_passed_on_once(process_hooks):
    _, passed_on = process_hooks
    for _ in range(2):
        with quiet_checkpoint_io():
            pass
    closed = types.SimpleNamespace(exc_value=RuntimeError("Event loop is closed"))
    other = types.SimpleNamespace(exc_value=RuntimeError("something else"))
    sys.unraisablehook(closed)
    sys.unraisablehook(other)
    assert passed_on == [other]  # the other error reaches the previous hook
    assert sys.unraisablehook.wraps == passed_on.append  # one wrapper, not one per entry


def test_only_errors_are_logged_inside_and_levels_come_back(process_hooks, caplog):
    orbax_logger = logging.getLogger("orbax")
    before = orbax_logger.level
    with caplog.at_level(logging.DEBUG, logger="orbax"):
        with quiet_checkpoint_io():
            orbax_logger.warning("optional metadata file missing")
            orbax_logger.error("a real error")
        orbax_logger.warning("after")
    messages = [r.getMessage() for r in caplog.records if r.name == "orbax"]
    assert messages == ["a real error", "after"]
    assert orbax_logger.level == before
