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
