"""One training run per workdir (sato_jax.training.workdir_lock)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import pytest

from sato_jax.training.workdir_lock import LOCK_NAME, WorkdirLock, WorkdirLockedError


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_lock_is_exclusive_and_released_on_exit(tmp_path):
    with WorkdirLock(str(tmp_path)):
        holder = json.loads((tmp_path / LOCK_NAME).read_text())
        assert holder == {"host": socket.gethostname(), "pid": os.getpid()}
        with pytest.raises(WorkdirLockedError, match=rf"pid {os.getpid()} on .*remove .*{LOCK_NAME}"):
            WorkdirLock(str(tmp_path)).acquire()
    assert not (tmp_path / LOCK_NAME).exists()


def test_stale_lock_of_a_dead_pid_on_this_host_is_taken_over_with_a_warning(tmp_path):
    pid = _dead_pid()
    (tmp_path / LOCK_NAME).write_text(json.dumps({"host": socket.gethostname(), "pid": pid}))
    warnings = []
    with WorkdirLock(str(tmp_path), warn=warnings.append):
        assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()
    assert len(warnings) == 1 and "stale lock" in warnings[0] and str(pid) in warnings[0]


def test_lock_held_from_another_host_is_not_taken(tmp_path):
    (tmp_path / LOCK_NAME).write_text(json.dumps({"host": "some-other-host", "pid": _dead_pid()}))
    with pytest.raises(WorkdirLockedError, match="on some-other-host"):
        WorkdirLock(str(tmp_path)).acquire()
    assert (tmp_path / LOCK_NAME).exists()


def test_old_unreadable_lock_is_taken_over_and_a_fresh_one_is_not(tmp_path):
    path = tmp_path / LOCK_NAME
    path.write_text("")
    with pytest.raises(WorkdirLockedError):
        WorkdirLock(str(tmp_path)).acquire()  # may be a run writing it right now
    os.utime(path, (0, 0))
    warnings = []
    with WorkdirLock(str(tmp_path), warn=warnings.append):
        pass
    assert warnings and "unreadable lock" in warnings[0]
