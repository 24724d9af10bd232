"""Shared settings and helpers of the training tests (not a test module).

The loop, CLI and step tests train the same smallest real model, so they compile the same
programs (once per test run: tests/conftest.py sets up one persistent compilation cache).
"""

from __future__ import annotations

import os

# The smallest real model: one decoder level (a plain transformer block), no encoder self-attention.
SMALL_MODEL = [
    "model.levels=[1]",
    "model.shortening=[]",
    "model.width=32",
    "model.encoder.width=32",
    "model.encoder.num_latents=8",
    "model.encoder.num_layers=0",
]

# ... with short windows: the training machinery is what is under test.
SMALL_RUN = SMALL_MODEL + [
    "data.window=32",
    "data.num_points=16",
    "data.procedural.num_meshes=16",
    "data.eval_fraction=0.25",
    "train.batch_size=2",
    "train.log_every=1",
    "train.warmup_steps=2",
    "train.eval_every=0",
    "checkpoint.every=0",
]


def truncate_checkpoint_arrays(state_dir) -> None:
    """Cut every array-data chunk file of an Orbax checkpoint's ``state`` (the files in its ``d/``
    folders) to half its length: a checkpoint that is complete on disk but no longer restores."""
    for root, _, files in os.walk(state_dir):
        if os.path.basename(root) == "d":
            for name in files:
                path = os.path.join(root, name)
                with open(path, "rb") as f:
                    data = f.read()
                with open(path, "wb") as f:
                    f.write(data[: len(data) // 2])
