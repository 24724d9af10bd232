"""Cached, grammar-masked sampling (SPEC §6).

``Sampler(cfg.model).generate(params, points, ...)`` — the jitted batch sampler;
``CachedDecoder`` — prefill / pure ``decode_step`` over the static KV cache of every hourglass level;
``grammar`` — the token state machine used as a sampling mask; ``load_params_for_inference``.
"""

from sato_jax.sampling.cache import CacheSpec, make_cache_spec
from sato_jax.sampling.checkpoint import InferenceCheckpointError, load_params_for_inference
from sato_jax.sampling.decoder import CachedDecoder
from sato_jax.sampling.sampler import DEFAULT_TEMPERATURE, Generation, Sampler, sampling_params

__all__ = [
    "DEFAULT_TEMPERATURE",
    "CacheSpec",
    "CachedDecoder",
    "Generation",
    "InferenceCheckpointError",
    "Sampler",
    "load_params_for_inference",
    "make_cache_spec",
    "sampling_params",
]
