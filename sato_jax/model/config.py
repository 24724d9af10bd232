"""Model section of the config (SPEC §4). Every size is a config value."""

from __future__ import annotations

import dataclasses
import warnings
from typing import Literal

from sato_jax.tokenizer import vocab


@dataclasses.dataclass
class EncoderConfig:
    """Point-cloud encoder (Hunyuan3D ShapeVAE-style), producing ``num_latents`` tokens."""

    width: int = 64
    heads: int = 4
    num_latents: int = 32  # condition tokens (paper: 1024)
    num_layers: int = 1  # self-attention layers after the cross-attention
    num_freqs: int = 8  # Fourier frequencies per coordinate
    mlp: Literal["swiglu", "gelu"] = "gelu"  # Hunyuan3D's ShapeVAE uses a GELU MLP
    mlp_ratio: float = 4.0
    query_sampling: Literal["fps", "random", "learned"] = "random"
    max_input_points: int = 0  # subsample the input cloud to this many (0 = use all)
    subsample_seed: int = 0  # seed of the fixed index subsets ("random" queries, max_input_points)
    # The cross-attention to the points computes its keys / values for heads/cross_head_groups heads
    # at a time (one rematerialised lax.scan step per group): the [B, P, H, Dh] K/V of all points
    # (81,920 at paper scale) never exist for every head at once. Same numerics; 1 = all heads at once.
    cross_head_groups: int = 1

    def validate(self):
        if self.width < 1 or self.heads < 1:
            raise ValueError(
                f"encoder.width and encoder.heads must be >= 1, got {self.width} and {self.heads}"
            )
        if self.mlp_ratio <= 0:
            raise ValueError(f"encoder.mlp_ratio must be > 0, got {self.mlp_ratio}")
        if self.width % self.heads:
            raise ValueError(f"encoder.width={self.width} is not divisible by encoder.heads={self.heads}")
        if self.num_latents < 1:
            raise ValueError("encoder.num_latents must be >= 1")
        if self.cross_head_groups < 1 or self.heads % self.cross_head_groups:
            raise ValueError(
                f"encoder.cross_head_groups={self.cross_head_groups} must be >= 1 and divide "
                f"encoder.heads={self.heads}"
            )
        if self.num_layers < 0 or self.num_freqs < 0 or self.max_input_points < 0:
            raise ValueError("encoder.num_layers, num_freqs and max_input_points must be >= 0")
        if (
            self.max_input_points
            and self.query_sampling != "learned"
            and self.max_input_points < self.num_latents
        ):
            raise ValueError(
                f"encoder.max_input_points={self.max_input_points} < num_latents={self.num_latents} "
                f"with query_sampling={self.query_sampling!r}"
            )


RematPolicy = Literal[
    "none",
    "full",
    "dots_saveable",
    "dots_with_no_batch_dims_saveable",
    "narrow_dots_saveable",
    "save_attention",
    "everything_saveable",
    "nothing_saveable",
]
REMAT_POLICIES = tuple(RematPolicy.__args__)
LEGACY_REMAT = {True: "full", False: "none"}
LEGACY_ATTENTION = {"xla": "dense"}


def remat_policy_name(remat: str | bool) -> str:
    """The policy name a (possibly legacy boolean) ``remat`` value stands for."""
    if isinstance(remat, bool):
        return LEGACY_REMAT[remat]
    if remat not in REMAT_POLICIES:
        raise ValueError(f"remat={remat!r} is not one of {list(REMAT_POLICIES)}")
    return remat


@dataclasses.dataclass
class ModelConfig:
    """Hourglass decoder over SATO tokens, cross-attending to the encoder's tokens.

    ``levels`` lists the number of blocks per hourglass level, outer→inner→outer
    (e.g. ``[4, 4, 5, 4, 4]``); ``shortening`` lists the factor between consecutive
    levels going inward (``len(levels) == 2 * len(shortening) + 1``).
    """

    width: int = 64
    heads: int = 4
    levels: list[int] = dataclasses.field(default_factory=lambda: [1, 1, 1])
    shortening: list[int] = dataclasses.field(default_factory=lambda: [3])
    mlp: Literal["swiglu", "gelu"] = "swiglu"
    mlp_ratio: float = 4.0
    vocab_size: int = vocab.PADDED_VOCAB_SIZE
    rope_theta: float = 10000.0
    window: int = 9216  # training window; sampling slides an attention window of this size
    compute_dtype: Literal["float32", "bfloat16"] = "float32"
    param_dtype: Literal["float32", "bfloat16"] = "float32"
    # Rematerialisation of every encoder / decoder block in the backward pass: "none", "full"
    # (save only the block inputs), "save_attention" (also the blockwise kernel's O and
    # log-sum-exp), "dots_saveable" (every weight projection and attention output),
    # "narrow_dots_saveable" (dots_saveable but for the MLP's hidden pair and the points' K/V,
    # recomputed), "dots_with_no_batch_dims_saveable" (the weight projections); legacy true / false
    # = full / none.
    remat: RematPolicy | bool = "none"
    # Run the identical blocks of each hourglass level, and the encoder's self-attention layers, as
    # one ``nn.scan`` each (MaxText's scan_layers): one traced / compiled block per level instead of
    # one per block, parameters stacked on a leading "layers" axis (``model/layer_stacking.py``
    # converts between the two layouts). Same numerics; a shorter compile of the paper model.
    scan_layers: bool = False
    # Attention of the full (training / prefill) pass (model/attention.py attend): "auto" = cuDNN
    # fused attention on GPU with bf16/fp16 compute (else blockwise), Pallas splash on TPU,
    # blockwise on CPU; "dense" = materialised [T, S] scores (legacy name "xla"); "blockwise" =
    # online softmax over [attention_block_q, attention_block_kv] blocks; "cudnn"; "splash".
    attention_impl: Literal["auto", "dense", "blockwise", "cudnn", "splash", "xla"] = "auto"
    attention_block_q: int = 512
    attention_block_kv: int = 1024
    encoder: EncoderConfig = dataclasses.field(default_factory=EncoderConfig)

    def validate(self):
        if len(self.levels) != 2 * len(self.shortening) + 1:
            raise ValueError(
                f"levels={self.levels} needs 2*len(shortening)+1 = {2 * len(self.shortening) + 1} entries"
            )
        if any(k < 1 for k in self.shortening):
            raise ValueError(f"shortening factors must be >= 1, got {self.shortening}")
        if self.width < 1 or self.heads < 1:
            raise ValueError(f"model.width and model.heads must be >= 1, got {self.width} and {self.heads}")
        if self.window < 1:
            raise ValueError(f"model.window must be >= 1, got {self.window}")
        if not self.rope_theta > 0:  # RoPE's angles divide by powers of it: 0 gives NaN at the first step
            raise ValueError(f"model.rope_theta must be > 0, got {self.rope_theta}")
        if self.width % self.heads:
            raise ValueError(f"width={self.width} is not divisible by heads={self.heads}")
        if (self.width // self.heads) % 2:
            raise ValueError(f"head dim width/heads={self.width // self.heads} must be even for RoPE")
        if any(n < 0 for n in self.levels):
            raise ValueError(f"levels must be >= 0 blocks each, got {self.levels}")
        if self.mlp_ratio <= 0:
            raise ValueError(f"mlp_ratio must be > 0, got {self.mlp_ratio}")
        if isinstance(self.remat, bool):
            new = LEGACY_REMAT[self.remat]
            warnings.warn(
                f"model.remat: {str(self.remat).lower()} is deprecated, use {new}", FutureWarning, 2
            )
            self.remat = new
        remat_policy_name(self.remat)
        if not isinstance(self.scan_layers, bool):
            raise ValueError(f"model.scan_layers must be true or false, got {self.scan_layers!r}")
        if self.attention_impl in LEGACY_ATTENTION:
            new = LEGACY_ATTENTION[self.attention_impl]
            warnings.warn(
                f"model.attention_impl: {self.attention_impl} is deprecated, use {new}", FutureWarning, 2
            )
            self.attention_impl = new
        if self.attention_block_q < 1 or self.attention_block_kv < 1:
            raise ValueError("model.attention_block_q and attention_block_kv must be >= 1")
        if self.attention_impl == "cudnn" and self.compute_dtype != "bfloat16":
            raise ValueError("attention_impl=cudnn needs compute_dtype=bfloat16")
        if self.vocab_size < vocab.VOCAB_SIZE:
            raise ValueError(f"vocab_size={self.vocab_size} < {vocab.VOCAB_SIZE} real token ids")


def config_key(cfg) -> tuple:
    """A hashable snapshot of a (nested) config dataclass's values: equal configs, equal keys.

    The config dataclasses hold lists, so they are not hashable themselves; jit's static arguments
    and caches of compiled programs (the sampler, :func:`sato_jax.model.model.build`) key on this.
    """
    if dataclasses.is_dataclass(cfg):
        return (type(cfg).__name__,) + tuple(
            (f.name, config_key(getattr(cfg, f.name))) for f in dataclasses.fields(cfg)
        )
    if isinstance(cfg, list | tuple):
        return tuple(config_key(v) for v in cfg)
    if isinstance(cfg, dict):
        return tuple(sorted((k, config_key(v)) for k, v in cfg.items()))
    return cfg
