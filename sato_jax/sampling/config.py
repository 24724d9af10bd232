"""Sampling section of the config: the defaults of ``python -m sato_jax.generate`` (its flags override).

``max_tokens: 0`` (the default) derives the budget from the data filters, :func:`max_tokens_for`:
the longest sequence any mesh the filters accept can have, ``1 + 9 · r · data.filters.max_faces``
tokens after BOS (EOS included), ``r`` the tokenizer's worst-case compression rate
(:func:`sato_jax.tokenizer.stats.max_tokens_per_face` / 9: 1.0 with faces counted as triangles).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sato_jax.data.config import DataConfig
from sato_jax.tokenizer.stats import max_tokens_per_face

DEFAULT_TEMPERATURE = 0.5  # paper Sec. 5


@dataclasses.dataclass
class SamplingConfig:
    """Decoding defaults. ``grammar: false`` is the paper's decoding: sample every real token freely
    and let the detokenizer discard the invalid ones (docs/sampling.md)."""

    max_tokens: int = 0  # tokens after BOS, EOS included; 0 = the longest mesh the data filters allow
    temperature: float = DEFAULT_TEMPERATURE  # 0 = greedy
    top_k: int = 0  # 0 = off
    top_p: float = 1.0  # 1 = off
    grammar: bool = True  # mask tokens by the token grammar (False: discard-only decoding)

    def validate(self):
        check_sampling_values(
            temperature=self.temperature, top_k=self.top_k, top_p=self.top_p, max_tokens=self.max_tokens,
            min_max_tokens=0,  # 0 = from the data filters
        )  # fmt: skip


INT32_MAX = 2**31 - 1
SEED_LIMIT = 2**32  # jax.random.key keeps the low 32 bits: seed 2^32 would repeat seed 0's keys


def check_sampling_values(
    *, temperature=0.0, top_k=0, top_p=1.0, max_tokens=1, min_max_tokens: int = 1
) -> None:
    """The one set of rules for sampling controls (scalars or per-row arrays), used by the config's
    ``sampling:`` section, the sampler (``sampler.sampling_params``) and ``generate``'s flags.
    Raises ValueError naming the control and the value."""
    for name, value in (
        ("temperature", temperature),
        ("top_k", top_k),
        ("top_p", top_p),
        ("max_tokens", max_tokens),
    ):
        arr = np.asarray(value, dtype=np.float64)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite, got {value}")
        if name in ("top_k", "max_tokens") and (np.abs(arr) > INT32_MAX).any():
            raise ValueError(f"{name} must be below 2^31, got {value}")
    if (np.asarray(temperature) < 0).any():
        raise ValueError(f"temperature must be >= 0, got {temperature}")
    if (np.asarray(top_k) < 0).any():
        raise ValueError(f"top_k must be >= 0 (0 = off), got {top_k}")
    p = np.asarray(top_p)
    if ((p <= 0) | (p > 1)).any():
        raise ValueError(f"top_p must lie in (0, 1], got {top_p}")
    if (np.asarray(max_tokens) < min_max_tokens).any():
        zero = " (0 = from the data filters)" if min_max_tokens == 0 else ""
        raise ValueError(f"max_tokens must be >= {min_max_tokens}{zero}, got {max_tokens}")


def check_seed(seed) -> None:
    """A sampling seed must lie in [0, 2^32): ``jax.random.key`` keeps its low 32 bits, so 2^32 would
    draw seed 0's tokens (and a negative seed or one past 2^64 is NumPy's / JAX's error)."""
    if not 0 <= int(seed) < SEED_LIMIT:
        raise ValueError(f"seed must be in [0, 2^32), got {seed}")


def max_tokens_for(data: DataConfig) -> int:
    """Tokens after BOS (EOS included) of the longest sequence a mesh passing ``data.filters`` encodes to."""
    per_face = max_tokens_per_face(data.mode, data.filters.count_faces_as)
    return 1 + per_face * int(data.filters.max_faces)


def resolve_max_tokens(sampling: SamplingConfig, data: DataConfig) -> int:
    """``sampling.max_tokens``, or (0) the data filters' bound :func:`max_tokens_for`."""
    return sampling.max_tokens or max_tokens_for(data)
