"""Shared settings of the training tests (not a test module).

The loop, CLI and step tests train the same smallest real model, so they compile the same
programs; a JAX persistent compilation cache shared by the whole pytest session (all xdist
workers and the subprocesses they start) compiles each program once.
"""

from __future__ import annotations

import contextlib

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


def session_cache_dir(tmp_path_factory) -> str:
    """A compilation-cache directory shared by every xdist worker of this pytest run."""
    root = tmp_path_factory.getbasetemp()
    if root.name.startswith("popen-gw"):  # xdist: one basetemp per worker under a common parent
        root = root.parent
    path = root / "jax_compilation_cache"
    path.mkdir(exist_ok=True)
    return str(path)


@contextlib.contextmanager
def persistent_compilation_cache(directory: str):
    """Use ``directory`` as JAX's persistent compilation cache inside this process, then restore."""
    import jax

    keys = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    old = {k: getattr(jax.config, k) for k in keys}
    jax.config.update("jax_compilation_cache_dir", directory)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    try:
        yield
    finally:
        for k, v in old.items():
            jax.config.update(k, v)


def cache_env(directory: str) -> dict:
    """Environment variables giving a subprocess the same persistent cache."""
    return {"JAX_COMPILATION_CACHE_DIR": directory, "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
