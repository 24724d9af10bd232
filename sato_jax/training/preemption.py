"""SIGTERM/SIGINT → "save and stop at the next step boundary" (preemption on TPU/GPU clusters)."""

from __future__ import annotations

import signal
import sys


class StopRequest:
    """Context manager that turns SIGTERM and the first SIGINT into a stop request.

    The train loop polls :attr:`requested` between steps, saves a checkpoint and exits cleanly.
    A second SIGINT (impatient Ctrl-C) raises ``KeyboardInterrupt`` at once. Previous handlers
    are restored on exit. Handlers can only be installed from the main thread; elsewhere the
    object still works as a manual flag (:meth:`request`).
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self):
        self.signal_name: str | None = None
        self._previous: dict = {}

    @property
    def requested(self) -> bool:
        return self.signal_name is not None

    def request(self, reason: str = "request") -> None:
        self.signal_name = self.signal_name or reason

    def _handle(self, signum, frame):
        name = signal.Signals(signum).name
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.request(name)
        print(
            f"\n{name} received: saving a checkpoint at the end of this step, then stopping", file=sys.stderr
        )

    def __enter__(self) -> StopRequest:
        try:
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        except ValueError:  # not the main thread
            self._previous = {}
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}
