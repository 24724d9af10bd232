"""Transformer blocks: the SwiGLU / GELU MLP, the decoder block and the encoder block (pre-norm).

Parameters stay in ``param_dtype``, compute runs in ``dtype``; norms and softmax in float32.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from sato_jax.model.attention import AttentionKernel, CrossAttention, SelfAttention
from sato_jax.model.config import remat_policy_name
from sato_jax.model.norms import SCALE_INIT, RMSNorm, rms_norm
from sato_jax.model.partitioning import constrain
from sato_jax.model.projection import (
    GROUP_KV,
    MLP_HIDDEN,
    fan_in_init,
    layer_param,
    logical_param,
    project,
    project_each,
)

Dtype = Any
ACT_AXES = ("batch", "length", "embed")


@jax.custom_vjp
def swiglu(gate: jax.Array, up: jax.Array) -> jax.Array:
    """silu(gate) · up, element-wise (gate, up [..., F] → [..., F]).

    Its VJP keeps only the two inputs and recomputes the sigmoid: one fused pass forward and
    one backward, where autodiff stored and re-read sigmoid and silu intermediates
    (memory-bound passes over [tokens, F] on XLA:CPU).
    """
    return nn.silu(gate) * up


def _swiglu_fwd(gate, up):
    return swiglu(gate, up), (gate, up)


def _swiglu_bwd(residuals, grad):
    gate, up = residuals
    sigmoid = jax.nn.sigmoid(gate)
    d_gate = grad * up * sigmoid * (1 + gate * (1 - sigmoid))  # d silu(g)/dg = σ(g)(1 + g(1 − σ(g)))
    return d_gate.astype(gate.dtype), (grad * gate * sigmoid).astype(up.dtype)


swiglu.defvjp(_swiglu_fwd, _swiglu_bwd)


def remat_block(cls: type[nn.Module], remat: str | bool, **kwargs) -> type[nn.Module]:
    """``cls`` rematerialised per ``model.remat``: "none" → cls itself, "full" → ``nn.remat`` (save
    only the inputs), any other name → ``nn.remat`` with that policy (``_POLICIES``)."""
    name = remat_policy_name(remat)
    if name == "none":
        return cls
    return nn.remat(cls, policy=_POLICIES[name](), **kwargs)


def scan_block(cls: type[nn.Module], length: int, broadcast_args: int) -> type[nn.Module]:
    """``length`` stacked copies of ``cls`` run by one ``nn.scan`` (MaxText's scan_layers).

    ``cls`` (already rematerialised by :func:`remat_block`, as MaxText puts remat inside the scan)
    is in carry form, ``(x, *args) -> (x, None)``; its ``broadcast_args`` other arguments are the
    same for every layer (positions, condition, window, segments). Every parameter gets a leading
    axis of size ``length`` whose logical name is "layers" (``model/partitioning.py``).
    """
    return nn.scan(
        cls,
        variable_axes={"params": 0},
        split_rngs={"params": True},
        in_axes=(nn.broadcast,) * broadcast_args,
        length=length,
        metadata_params={nn.PARTITION_NAME: "layers"},
    )


def _names(*names):
    return jax.checkpoint_policies.save_only_these_names(*names)


def _both(a, b):
    return jax.checkpoint_policies.save_from_both_policies(a, b)


# The model's matmuls against weights are custom_vjp ``project`` calls and its attention kernels
# custom_vjp too, invisible to the dot-based policies; they are matched by their checkpoint names
# ("projection", "attention_out" / "attention_lse": the blockwise kernel's O and log-sum-exp), and
# the two widest projections by their own: the MLP's hidden pair (4·D per token, MLP_HIDDEN) and a
# head group's K/V of all the encoder's points (GROUP_KV, attention.grouped_cross_attention).
_PROJECTIONS = ("projection", MLP_HIDDEN, GROUP_KV)
_ATTENTION = ("attention_out", "attention_lse")
_POLICIES = {
    "full": lambda: None,  # save nothing but the block inputs
    "nothing_saveable": lambda: jax.checkpoint_policies.nothing_saveable,
    "everything_saveable": lambda: jax.checkpoint_policies.everything_saveable,
    "save_attention": lambda: _names(*_ATTENTION),
    "dots_saveable": lambda: _both(jax.checkpoint_policies.dots_saveable, _names(*_PROJECTIONS, *_ATTENTION)),
    "dots_with_no_batch_dims_saveable": lambda: _both(
        jax.checkpoint_policies.dots_with_no_batch_dims_saveable, _names(*_PROJECTIONS)
    ),
    # dots_saveable but for the MLP's hidden pair and the points' K/V, recomputed: about half the
    # memory (stage 1 on v5e-16), and still no recompute of the other matmuls (docs/tpu.md).
    "narrow_dots_saveable": lambda: _both(
        jax.checkpoint_policies.dots_saveable, _names("projection", *_ATTENTION)
    ),
}


class Mlp(nn.Module):
    """SwiGLU (hidden = mlp_ratio·D, two input projections) or GELU MLP."""

    kind: str = "swiglu"
    mlp_ratio: float = 4.0
    dtype: Dtype = jnp.float32
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        width = x.shape[-1]
        hidden = int(round(width * self.mlp_ratio))
        n_in = 2 if self.kind == "swiglu" else 1
        wi = logical_param(
            self, "wi", fan_in_init(1, 2), (n_in, width, hidden), (None, "embed", "mlp"), self.param_dtype
        )
        wo = logical_param(self, "wo", fan_in_init(0, 1), (hidden, width), ("mlp", "embed"), self.param_dtype)
        x = x.astype(self.dtype)
        if self.kind == "swiglu":
            gate, up = project_each("btd,df->btf", x, wi.astype(self.dtype), name=MLP_HIDDEN)
            h = swiglu(gate, up)
        elif self.kind == "gelu":
            h = nn.gelu(project("btd,df->btf", x, wi[0].astype(self.dtype), name=MLP_HIDDEN))
        else:
            raise ValueError(f"unknown mlp kind {self.kind!r} (expected 'swiglu' or 'gelu')")
        h = constrain(h, ("batch", "length", "mlp"))
        return project("btf,fd->btd", h, wo.astype(self.dtype))


class DecoderBlock(nn.Module):
    """Pre-norm block: causal self-attention (RoPE) → cross-attention to cond → MLP."""

    width: int
    cond_width: int
    heads: int
    mlp: str = "swiglu"
    mlp_ratio: float = 4.0
    rope_theta: float = 10000.0
    dtype: Dtype = jnp.float32
    param_dtype: Dtype = jnp.float32
    attention_impl: AttentionKernel | str | None = None  # see attention.attend

    def setup(self):
        kw = dict(dtype=self.dtype, param_dtype=self.param_dtype)
        impl = dict(attention_impl=self.attention_impl)
        self.self_norm = RMSNorm(**kw)
        self.self_attn = SelfAttention(
            self.width, self.heads, causal=True, rope_theta=self.rope_theta, **kw, **impl
        )
        self.cross_norm = RMSNorm(**kw)
        self.cross_attn = CrossAttention(self.width, self.cond_width, self.heads, **kw, **impl)
        self.mlp_norm = RMSNorm(**kw)
        self.mlp_block = Mlp(self.mlp, self.mlp_ratio, **kw)

    def cond_kv(self, cond: jax.Array) -> tuple[jax.Array, jax.Array]:
        """This block's cross-attention K/V [B, M, H, Dh] of the condition tokens (precompute once)."""
        return self.cross_attn.project_kv(cond)

    def __call__(
        self,
        x: jax.Array,
        positions: jax.Array | None,
        cond,
        sliding_window: int | None = None,
        cache: dict | None = None,
        segments: tuple[jax.Array, jax.Array] | None = None,
    ):
        """x [B, T, D] → [B, T, D]; cond: [B, M, Dc] tokens or this block's (k, v).

        ``sliding_window`` is positional (static argnum 4 under remat). ``segments`` (packed rows,
        training only): (token segment ids [B, T], condition-token segment ids [1, M]) int32.

        With ``cache`` returns (y, new_cache) — see :meth:`SelfAttention.__call__`.
        """
        x = constrain(x, ACT_AXES)
        h = self.self_norm(x)
        token_segments = None if segments is None else segments[0]
        if cache is None:
            x = x + self.self_attn(h, positions, sliding_window=sliding_window, segment_ids=token_segments)
        else:
            a, cache = self.self_attn(h, positions, sliding_window=sliding_window, cache=cache)
            x = x + a
        with jax.named_scope("cross_attention"):  # a profile name only
            x = x + self.cross_attn(self.cross_norm(x), cond, segments)
        x = x + self.mlp_block(self.mlp_norm(x))
        x = constrain(x, ACT_AXES)
        return x if cache is None else (x, cache)


class ScannedDecoderBlock(DecoderBlock):
    """A :class:`DecoderBlock` in ``nn.scan``'s carry form (training pass, no cache):
    ``(x, positions, cond, sliding_window, segments) -> (x, None)``."""

    def __call__(self, x, positions, cond, sliding_window=None, segments=None):  # noqa: D102
        return DecoderBlock.__call__(self, x, positions, cond, sliding_window, None, segments), None


class EncoderBlock(nn.Module):
    """Pre-norm encoder block: (cross-attention to points | bidirectional self-attention) → MLP."""

    width: int
    heads: int
    cross: bool = False
    mlp: str = "gelu"
    mlp_ratio: float = 4.0
    dtype: Dtype = jnp.float32
    param_dtype: Dtype = jnp.float32
    attention_impl: AttentionKernel | str | None = None  # see attention.attend
    cross_head_groups: int = 1  # cross blocks: K/V of heads/cross_head_groups heads at a time

    @nn.compact
    def __call__(
        self, x: jax.Array, context: jax.Array | None = None, point_kernel: jax.Array | None = None
    ) -> jax.Array:
        """x [B, M, D] (queries); context (cross blocks only): point features [B, P, D], or with
        ``point_kernel`` [C, D] the points' Fourier features [B, P, C], projected by it (the
        encoder's ``point_proj``) and normalised inside each head group's step (needs
        ``cross_head_groups`` > 1): the [B, P, D] features are then never held whole."""
        kw = dict(dtype=self.dtype, param_dtype=self.param_dtype)
        x = constrain(x, ("batch", "latents", "embed"))
        h = RMSNorm(name="attn_norm", **kw)(x)
        if self.cross:
            if point_kernel is None:
                ctx, cond_of = RMSNorm(name="context_norm", **kw)(context), None
            else:
                ctx = context
                scale = layer_param(
                    "context_norm", "scale", SCALE_INIT, (self.width,), ("embed",), self.param_dtype
                )

                def cond_of(feats):  # Dense(point_proj) then RMSNorm(context_norm), as unfused
                    points = project(
                        "...d,df->...f", feats.astype(self.dtype), point_kernel.astype(self.dtype)
                    )
                    return rms_norm(points, scale, dtype=self.dtype)

            attn = CrossAttention(
                self.width,
                self.width,
                self.heads,
                name="attn",
                attention_impl=self.attention_impl,
                head_groups=self.cross_head_groups,
                **kw,
            )
            x = x + attn(h, ctx, cond_of=cond_of)
        else:
            attn = SelfAttention(
                self.width,
                self.heads,
                causal=False,
                use_rope=False,
                name="attn",
                attention_impl=self.attention_impl,
                **kw,
            )
            x = x + attn(h, None)
        x = x + Mlp(self.mlp, self.mlp_ratio, name="mlp", **kw)(RMSNorm(name="mlp_norm", **kw)(x))
        return constrain(x, ("batch", "latents", "embed"))


class ScannedEncoderBlock(EncoderBlock):
    """A self-attention :class:`EncoderBlock` in ``nn.scan``'s carry form: ``x -> (x, None)``."""

    def __call__(self, x: jax.Array) -> tuple[jax.Array, None]:  # noqa: D102
        return EncoderBlock.__call__(self, x), None
