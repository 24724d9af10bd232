"""Sampling section of the config: the defaults of ``python -m sato_jax.generate`` (its flags override).

``max_tokens: 0`` (the default) derives the budget from the data filters, :func:`max_tokens_for`:
the longest sequence any mesh the filters accept can have, ``1 + 9 · r · data.filters.max_faces``
tokens after BOS (EOS included), ``r`` the tokenizer's worst-case compression rate
(:func:`sato_jax.tokenizer.stats.max_tokens_per_face` / 9: 1.0 with faces counted as triangles).
"""

from __future__ import annotations

import dataclasses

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
        if self.max_tokens < 0:
            raise ValueError(f"max_tokens must be >= 0 (0 = from the data filters), got {self.max_tokens}")
        if not self.temperature >= 0:  # NaN too
            raise ValueError(f"temperature must be >= 0, got {self.temperature}")
        if self.top_k < 0:
            raise ValueError(f"top_k must be >= 0 (0 = off), got {self.top_k}")
        if not 0 < self.top_p <= 1:
            raise ValueError(f"top_p must lie in (0, 1], got {self.top_p}")


def max_tokens_for(data: DataConfig) -> int:
    """Tokens after BOS (EOS included) of the longest sequence a mesh passing ``data.filters`` encodes to."""
    per_face = max_tokens_per_face(data.mode, data.filters.count_faces_as)
    return 1 + per_face * int(data.filters.max_faces)


def resolve_max_tokens(sampling: SamplingConfig, data: DataConfig) -> int:
    """``sampling.max_tokens``, or (0) the data filters' bound :func:`max_tokens_for`."""
    return sampling.max_tokens or max_tokens_for(data)
