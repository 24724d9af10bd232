"""Cached, grammar-masked sampling (SPEC §6).

``Sampler(cfg.model).generate(params, points, ...)`` — the jitted batch sampler;
``CachedDecoder`` — prefill / pure ``decode_step`` over the static KV cache of every hourglass level;
``grammar`` — the token state machine used as a sampling mask; ``load_params_for_inference``;
``SamplingConfig`` (``sato_jax.sampling.config``) — the config's ``sampling:`` section;
``pick_nearest`` (``sato_jax.sampling.rerank``) — best-of-K: the candidate nearest to the input cloud.

The names below are imported lazily (PEP 562): the composed ``sato_jax.config`` imports the leaf
``sato_jax.sampling.config``, and ``sampling.checkpoint`` imports ``sato_jax.config`` in turn.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "DEFAULT_TEMPERATURE": "sato_jax.sampling.config",
    "SamplingConfig": "sato_jax.sampling.config",
    "CacheSpec": "sato_jax.sampling.cache",
    "make_cache_spec": "sato_jax.sampling.cache",
    "trained_windows": "sato_jax.sampling.cache",
    "InferenceCheckpointError": "sato_jax.sampling.checkpoint",
    "load_params_for_inference": "sato_jax.sampling.checkpoint",
    "CachedDecoder": "sato_jax.sampling.decoder",
    "Generation": "sato_jax.sampling.sampler",
    "Sampler": "sato_jax.sampling.sampler",
    "sampling_params": "sato_jax.sampling.sampler",
    "pick_nearest": "sato_jax.sampling.rerank",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'sato_jax.sampling' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__():
    return __all__
