"""One training run per workdir: a lock file ``WORKDIR/train.lock`` held by process 0.

Two runs writing one workdir at once would interleave metrics.jsonl and share (and delete) each
other's checkpoints. The lock records ``{"host", "pid"}``; it is created atomically (``O_EXCL``)
and removed when the run ends. A lock whose pid is dead on this host (a run killed with
SIGKILL) is stale and is taken over with a warning; a live one, or one held from another host
(whose pid cannot be checked from here), is an error naming the holder and the file.
"""

from __future__ import annotations

import json
import os
import socket
import time
from collections.abc import Callable

LOCK_NAME = "train.lock"
# An empty / unparseable lock file older than this was left by a run killed between creating and
# writing it (younger: a run writing it right now).
_UNREADABLE_GRACE_S = 5.0


class WorkdirLockedError(RuntimeError):
    """Another run holds the workdir; the message names it and the lock file."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, owned by someone else
        return True
    return True


class WorkdirLock:
    """``with WorkdirLock(workdir, warn):`` holds ``workdir/train.lock`` for the block."""

    def __init__(self, workdir: str, warn: Callable[[str], None] = print):
        self.path = os.path.join(workdir, LOCK_NAME)
        self.warn = warn
        self._held = False

    def acquire(self) -> None:
        me = {"host": socket.gethostname(), "pid": os.getpid()}
        for _ in range(2):  # a second try after removing a stale lock
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                holder = self._read_holder()
                if not holder and time.time() - os.path.getmtime(self.path) > _UNREADABLE_GRACE_S:
                    self.warn(f"warning: taking over the unreadable lock {self.path}")
                    os.remove(self.path)
                    continue
                if holder.get("host") == me["host"] and not _pid_alive(int(holder.get("pid", -1))):
                    self.warn(
                        f"warning: taking over the stale lock {self.path} (pid {holder.get('pid')} "
                        f"on {holder.get('host')} is not running)"
                    )
                    os.remove(self.path)
                    continue
                raise WorkdirLockedError(
                    f"{os.path.dirname(self.path)} is in use by another training run (pid "
                    f"{holder.get('pid')} on {holder.get('host')}); wait for it, choose another --workdir, "
                    f"or remove {self.path} if that run is gone"
                ) from None
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
            self._held = True
            return
        raise WorkdirLockedError(f"could not take {self.path}: it keeps reappearing")

    def _read_holder(self) -> dict:
        try:
            with open(self.path) as f:
                holder = json.load(f)
            return holder if isinstance(holder, dict) else {}
        except (OSError, ValueError):
            return {}

    def release(self) -> None:
        if self._held:
            self._held = False
            try:
                os.remove(self.path)
            except FileNotFoundError:
                pass

    def __enter__(self) -> WorkdirLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()
