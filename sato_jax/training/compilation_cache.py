"""JAX's persistent compilation cache for the trainer (``train.compilation_cache``).

A restart of a run (``--resume`` after a preemption, a crash, a new allocation) compiles the same
programs again — minutes at paper scale (docs/tpu.md). With the cache on, process 0 writes each
compiled program to ``WORKDIR/compilation_cache`` and every later start of that workdir loads it
instead of compiling. ``JAX_COMPILATION_CACHE_DIR``, when set, is JAX's own setting and wins.
"""

from __future__ import annotations

import os

import jax

from sato_jax.training.config import TrainConfig

CACHE_SUBDIR = "compilation_cache"


def use_compilation_cache(train_cfg: TrainConfig, workdir: str) -> str | None:
    """Point JAX's persistent cache at ``workdir/compilation_cache``; returns the directory in use.

    Call before the first compilation of the process (JAX opens its cache once). ``None`` when
    ``train.compilation_cache`` is false and ``JAX_COMPILATION_CACHE_DIR`` is not set.
    """
    from_env = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if from_env:
        return from_env
    if not train_cfg.compilation_cache:
        return None
    path = os.path.abspath(os.path.join(workdir, CACHE_SUBDIR))
    jax.config.update("jax_compilation_cache_dir", path)
    return path
