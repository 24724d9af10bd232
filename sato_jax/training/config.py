"""Train / checkpoint sections of the config (SPEC §5); the mesh section is ``model/mesh_axes.py``'s."""

from __future__ import annotations

import dataclasses
from typing import Literal


@dataclasses.dataclass
class TrainConfig:
    """Optimization and logging. ``batch_size`` is global (all processes, all devices)."""

    steps: int = 100
    batch_size: int = 8  # global, across all processes
    seed: int = 0
    lr: float = 1e-4  # peak learning rate (cosine) or the constant rate
    min_lr: float = 1e-5  # cosine end value
    warmup_steps: int = 10  # linear warm-up from lr / warmup_steps to lr
    schedule: Literal["cosine", "constant"] = "cosine"
    weight_decay: float = 0.1  # AdamW, applied to matrices only (ndim >= 2)
    adam_b1: float = 0.9
    adam_b2: float = 0.95
    adam_eps: float = 1e-8
    clip_norm: float = 1.0  # global-norm clipping; 0 = off
    grad_accum: int = 1  # micro-batches per optimizer step (the global batch is split)
    log_every: int = 10
    eval_every: int = 0  # 0 = never
    eval_batches: int = 2
    init_from: str | None = None  # params only (stage II from I, stage III from I/II)
    record_example_ids: bool = False  # debug: WORKDIR/example_ids/process_<i>.jsonl, each step's source ids
    log_mfu_goodput: bool = True  # mfu, hfu, TFLOP/s and goodput in every train record (training.md)
    # "A:B" (quoted in YAML): a jax.profiler trace of steps A..B to WORKDIR/profile/. An int is only
    # accepted to say what went wrong: YAML 1.1 reads an unquoted 20:25 as the base-60 number 1225.
    profile_steps: str | int = ""
    profile_all_processes: bool = False  # trace on every process, not only process 0
    # JAX's persistent compilation cache in WORKDIR/compilation_cache: a restart loads the compiled
    # step instead of compiling it again (JAX_COMPILATION_CACHE_DIR, when set, wins)
    compilation_cache: bool = True

    def profile_range(self) -> tuple[int, int] | None:
        """``profile_steps`` "A:B" as (A, B), steps A to B inclusive; None when unset.

        Raises ValueError naming the range unless 1 <= A <= B <= ``steps``.
        """
        text = self.profile_steps
        if isinstance(text, int):
            raise ValueError(
                f"train.profile_steps={text} is a number: quote the range, e.g. train.profile_steps='20:25' "
                "(YAML reads an unquoted 20:25 as the base-60 number 1225)"
            )
        if not text:
            return None
        try:
            first, last = (int(part) for part in text.split(":"))
        except ValueError:
            raise ValueError(f"train.profile_steps={text!r} must be 'A:B' (steps A to B inclusive)") from None
        if not 1 <= first <= last:
            raise ValueError(f"train.profile_steps={text!r}: need 1 <= A <= B")
        if last > self.steps:
            raise ValueError(
                f"train.profile_steps={text!r} ends past the last step (train.steps={self.steps})"
            )
        return first, last

    def validate(self):
        if self.steps < 0 or self.batch_size < 1 or self.grad_accum < 1:
            raise ValueError("train.steps >= 0, train.batch_size >= 1, train.grad_accum >= 1 required")
        if self.batch_size % self.grad_accum:
            raise ValueError(
                f"train.batch_size={self.batch_size} is not divisible by train.grad_accum={self.grad_accum}"
            )
        if not self.lr > 0 or self.min_lr < 0 or self.min_lr > self.lr:
            raise ValueError(
                f"need 0 <= train.min_lr <= train.lr and train.lr > 0, got {self.min_lr}, {self.lr}"
            )
        if self.warmup_steps < 0 or self.clip_norm < 0 or self.weight_decay < 0:
            raise ValueError("train.warmup_steps, train.clip_norm and train.weight_decay must be >= 0")
        if self.log_every < 1 or self.eval_every < 0 or self.eval_batches < 1:
            raise ValueError("train.log_every >= 1, train.eval_every >= 0, train.eval_batches >= 1 required")
        self.profile_range()


@dataclasses.dataclass
class CheckpointConfig:
    """Orbax checkpoints, under ``WORKDIR/checkpoints`` unless ``dir`` is set."""

    dir: str = ""  # e.g. gs://bucket/run/checkpoints: multi-host jobs need a path every host can write
    every: int = 100  # save every N steps (0 = only at the end and on SIGTERM/SIGINT)
    keep: int = 3  # keep the newest N checkpoints
    async_save: bool = True  # write in a background thread while training continues

    def validate(self):
        if self.every < 0 or self.keep < 1:
            raise ValueError(
                f"checkpoint.every >= 0 and checkpoint.keep >= 1 required, got {self.every}, {self.keep}"
            )
