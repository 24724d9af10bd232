"""Profiles on demand: a ``jax.profiler`` trace of train steps A to B (``train.profile_steps: "A:B"``).

The trace goes to ``WORKDIR/profile/`` (``plugins/profile/<run>/<host>.xplane.pb``, which
TensorBoard's profile plugin / xprof read, plus ``perfetto_trace.json.gz``). Each step the loop
runs is a ``jax.profiler.StepTraceAnnotation("train", step_num=N)``, so the trace view shows the
steps by number; the model's ``jax.named_scope``s (encoder, hourglass levels, shortening,
upsampling, cross-attention, loss, optimizer update) name the ops inside them.

:class:`ProfileHook`: the trace starts after step A − 1's hooks (when the hook is built if A is the
run's first step: that trace then also holds the compile) and stops after step B's hooks. The
range is ``TrainConfig.profile_range`` (checked when the config loads: a bad one is exit 2).
"""

from __future__ import annotations

import os
from collections.abc import Callable

import jax

from sato_jax.training.hooks import Hook, StepInfo


class ProfileHook(Hook):
    """Traces steps ``first`` to ``last`` into ``log_dir`` (last in the hook list).

    ``start_step``: the step this call starts after (a resumed run); a range already passed is said
    and skipped. ``enabled`` False (a process other than 0 unless all were asked): does nothing.
    """

    restarts_interval = True  # starting / writing a trace is not training throughput

    def __init__(
        self, first: int, last: int, log_dir: str, start_step: int, say: Callable[[str], None], enabled: bool
    ):
        self.first, self.last, self.log_dir, self.say = first, last, log_dir, say
        self.enabled, self.active = enabled, False
        if enabled and first <= start_step:
            self.say(
                f"train.profile_steps {first}:{last}: step {first} is already done (resumed at {start_step}); no trace"
            )
            self.enabled = False
        elif enabled and first == start_step + 1:
            self._start()

    def _start(self) -> None:
        os.makedirs(self.log_dir, exist_ok=True)
        jax.profiler.start_trace(self.log_dir, create_perfetto_trace=True)
        self.active = True

    def due(self, info: StepInfo) -> bool:
        return self.enabled and (
            info.step == self.first - 1 or info.step == self.last or info.stop_reason is not None
        )

    def run(self, info: StepInfo) -> None:
        if info.step == self.first - 1 and not self.active:
            self._start()
        elif self.active and (info.step == self.last or info.stop_reason is not None):
            self.close()
            self.say(f"profile of steps {self.first}:{info.step} written to {self.log_dir}")

    def close(self) -> None:
        if self.active:
            self.active = False
            jax.profiler.stop_trace()
