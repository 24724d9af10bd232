"""Train / checkpoint / mesh sections of the config (SPEC §5)."""

from __future__ import annotations

import dataclasses
from typing import Literal, Optional


@dataclasses.dataclass
class TrainConfig:
    steps: int = 100
    batch_size: int = 8  # global, across all processes
    seed: int = 0
    lr: float = 1e-4
    min_lr: float = 1e-5
    warmup_steps: int = 10
    schedule: Literal["cosine", "constant"] = "cosine"
    weight_decay: float = 0.1
    adam_b1: float = 0.9
    adam_b2: float = 0.95
    clip_norm: float = 1.0
    grad_accum: int = 1
    log_every: int = 10
    eval_every: int = 0  # 0 = never
    eval_batches: int = 2
    init_from: Optional[str] = None  # params only (stage II from I, stage III from I/II)

    def validate(self):
        if self.steps < 0 or self.batch_size < 1 or self.grad_accum < 1:
            raise ValueError("train.steps >= 0, train.batch_size >= 1, train.grad_accum >= 1 required")


@dataclasses.dataclass
class CheckpointConfig:
    every: int = 100
    keep: int = 3
    async_save: bool = True


@dataclasses.dataclass
class MeshConfig:
    """Device-mesh axis sizes; -1 takes the remaining devices (at most one axis)."""

    data: int = -1
    fsdp: int = 1
    tensor: int = 1

    def validate(self):
        sizes = (self.data, self.fsdp, self.tensor)
        if sum(s == -1 for s in sizes) > 1:
            raise ValueError(f"at most one mesh axis may be -1, got {sizes}")
        if any(s == 0 or s < -1 for s in sizes):
            raise ValueError(f"mesh axis sizes must be positive or -1, got {sizes}")
