"""Transformer layers with logical axis names on every parameter (Flax linen).

All modules keep parameters in ``param_dtype`` and compute in ``dtype`` (the compute
dtype); softmax and norms run in float32. Attention is written as pure pieces that the
cached sampler calls with the same parameters:

* :meth:`SelfAttention.project_qkv` — x [B, T, D] + absolute positions [B, T] →
  q, k, v [B, T, H, Dh] (RoPE applied to q and k);
* :func:`attend` — q [B, T, H, Dh] against k, v [B, S, H, Dh] with query / key positions
  (causal, optional sliding window, key position −1 = empty cache slot);
* :meth:`SelfAttention.project_out` — [B, T, H, Dh] → [B, T, D].

Sliding window ``W``: a query at position p sees keys at positions p−W < s ≤ p (``W``
keys including itself, the Gemma convention).
"""

from __future__ import annotations

import functools
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from sato_jax.model.partitioning import constrain

Dtype = Any
ACT_AXES = ("batch", "length", "embed")


def _fan_in_init(in_axis, out_axis):
    return nn.initializers.variance_scaling(
        1.0, "fan_in", "truncated_normal", in_axis=in_axis, out_axis=out_axis
    )


def _expand_ellipsis(spec: str, x_ndim: int) -> str:
    """``"...d,df->...f"`` → ``"ABd,df->ABf"`` for a rank-3 x (explicit letters for the VJP's specs)."""
    if "..." not in spec:
        return spec
    x_spec = spec.split(",")[0]
    n = x_ndim - (len(x_spec) - 3)
    letters = "".join(c for c in "ABCDEFGHIJKLMNOPQRSTUVWXYZ" if c not in spec)[:n]
    return spec.replace("...", letters)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 3))
def _project(spec: str, x: jax.Array, kernel: jax.Array, out_dtype) -> jax.Array:
    return jnp.einsum(spec, x, kernel, preferred_element_type=out_dtype)


def _project_fwd(spec, x, kernel, out_dtype):
    return _project(spec, x, kernel, out_dtype), (x, kernel)


def _project_bwd(spec, out_dtype, residuals, grad):
    x, kernel = residuals
    inputs, out = spec.split("->")
    x_spec, kernel_spec = inputs.split(",")
    grad = grad.astype(x.dtype)
    d_x = jnp.einsum(f"{out},{kernel_spec}->{x_spec}", grad, kernel)
    # The smaller operand goes first, its kernel dimensions leading the einsum's output: XLA's
    # dot then transposes only it; the kernel-sized result is transposed into place after.
    (a, a_spec), (b, b_spec) = sorted(((x, x_spec), (grad, out)), key=lambda pair: pair[0].size)
    natural = "".join(c for c in a_spec if c in kernel_spec) + "".join(
        c for c in b_spec if c in kernel_spec and c not in a_spec
    )
    d_kernel = jnp.einsum(f"{a_spec},{b_spec}->{natural}", a, b)
    d_kernel = jnp.transpose(d_kernel, [natural.index(c) for c in kernel_spec])
    return d_x.astype(x.dtype), d_kernel.astype(kernel.dtype)


_project.defvjp(_project_fwd, _project_bwd)


def project(spec: str, x: jax.Array, kernel: jax.Array, out_dtype=None) -> jax.Array:
    """``jnp.einsum(spec, x, kernel)`` for an activation x and a weight kernel, same result.

    Its VJP is written out as two einsums, d_x = grad·kernel and d_kernel = x·grad, the latter
    with the smaller of x and grad as the operand XLA:CPU transposes. Autodiff's transposed
    dot_general often makes it copy the larger one (e.g. the [tokens, 4·D] gradient of an MLP
    up-projection): 1.5× faster weight-gradient matmuls for a [4104, 256] × [256, 2048] projection.
    ``out_dtype``: ``preferred_element_type`` of the forward einsum (e.g. float32 logits).
    """
    return _project(_expand_ellipsis(spec, x.ndim), x, kernel, out_dtype)


def project_each(spec: str, x: jax.Array, stacked_kernel: jax.Array) -> tuple[jax.Array, ...]:
    """``project(spec, x, kernel)`` for each kernel of a stack [S, ...] (e.g. q, k, v), as a tuple.

    Separate projections rather than one einsum over the stack and a slice of its output:
    autodiff turns each output slice into a zero-padded stack-sized gradient and sums them,
    three full passes over a [S, B, T, ...] buffer (~5 % of the small-config step on XLA:CPU);
    here d_x is a sum of S matmuls and only the small kernel gradient is stacked.
    """
    return tuple(project(spec, x, stacked_kernel[i]) for i in range(stacked_kernel.shape[0]))


def logical_param(module: nn.Module, name: str, init, shape: tuple[int, ...], axes, dtype) -> jax.Array:
    """A parameter annotated with logical axes (returned unboxed)."""
    return module.param(name, nn.with_logical_partitioning(init, axes), shape, dtype)


class RMSNorm(nn.Module):
    """Root-mean-square norm over the last axis, in float32, with a learned scale ("embed")."""

    eps: float = 1e-6
    dtype: Dtype = jnp.float32
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        scale = logical_param(
            self, "scale", nn.initializers.ones, (x.shape[-1],), ("embed",), self.param_dtype
        )
        x32 = x.astype(jnp.float32)
        y = x32 * jax.lax.rsqrt(jnp.mean(x32 * x32, axis=-1, keepdims=True) + self.eps)
        return (y * scale.astype(jnp.float32)).astype(self.dtype)


class Dense(nn.Module):
    """y = x @ W for 2-D kernels with logical axes ``axes = (in, out)`` (no bias)."""

    features: int
    axes: tuple[str, str]
    dtype: Dtype = jnp.float32
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        kernel = logical_param(
            self, "kernel", _fan_in_init(0, 1), (x.shape[-1], self.features), self.axes, self.param_dtype
        )
        return project("...d,df->...f", x.astype(self.dtype), kernel.astype(self.dtype))


def rope(x: jax.Array, positions: jax.Array, theta: float) -> jax.Array:
    """Rotary position embedding (half-split convention).

    x: [B, T, H, Dh] (Dh even); positions: [B, T] int32 absolute positions.
    Returns x rotated, same shape and dtype; the angles are computed in float32.
    """
    half = x.shape[-1] // 2
    freq = theta ** (-jnp.arange(half, dtype=jnp.float32) / half)  # [Dh/2]
    angle = positions.astype(jnp.float32)[..., None, None, None] * freq  # [B, T, 1, 1, Dh/2]
    sin, cos = jnp.sin(angle), jnp.cos(angle)
    # Halves (x1, x2) as an axis of size 2: out = (x1·cos − x2·sin, x2·cos + x1·sin) is then one
    # element-wise expression over x and its flipped halves, no concatenate (slow on XLA:CPU).
    halves = x.astype(jnp.float32).reshape(*x.shape[:-1], 2, half)  # [B, T, H, 2, Dh/2]
    signed_sin = jnp.array([[-1.0], [1.0]], jnp.float32) * sin  # [B, T, 1, 2, Dh/2]
    out = halves * cos + jnp.flip(halves, axis=-2) * signed_sin
    return out.reshape(x.shape).astype(x.dtype)


def attend(
    q: jax.Array,
    k: jax.Array,
    v: jax.Array,
    q_positions: jax.Array | None = None,
    k_positions: jax.Array | None = None,
    *,
    causal: bool = True,
    sliding_window: int | None = None,
    implementation: str | None = None,
) -> jax.Array:
    """Scaled dot-product attention.

    q: [B, T, H, Dh]; k, v: [B, S, H, Dh]; returns [B, T, H, Dh] in q's dtype (softmax in float32).
    Without positions and with ``causal`` the keys are the queries' own sequence (S == T)
    and the mask is the plain causal (optionally banded) one. With ``q_positions`` [B, T]
    and ``k_positions`` [B, S] (int32, −1 = empty slot) the mask is computed from positions:
    key visible iff 0 ≤ k_pos ≤ q_pos and q_pos − k_pos < sliding_window — the cached path.
    ``causal=False`` and no positions: full (cross / encoder) attention.
    Position-free paths: ``implementation`` "xla" / None runs :func:`dense_attention`; "cudnn"
    (GPU, bf16/fp16) runs ``jax.nn.dot_product_attention``'s fused kernel, which never
    materialises the [T, S] scores.
    """
    if q_positions is None and k_positions is None:
        if implementation in (None, "xla"):
            return dense_attention(q, k, v, causal, sliding_window)
        window = None if sliding_window is None else (int(sliding_window) - 1, 0)
        return jax.nn.dot_product_attention(
            q,
            k,
            v,
            is_causal=causal,
            local_window_size=window if causal else None,
            implementation=implementation,
        ).astype(q.dtype)
    if q_positions is None or k_positions is None:
        raise ValueError("attend: give both q_positions and k_positions, or neither")
    mask = _visible(q_positions[:, None, :, None], k_positions[:, None, None, :], sliding_window)
    return jax.nn.dot_product_attention(q, k, v, mask=mask).astype(q.dtype)


def _visible(q_pos: jax.Array, k_pos: jax.Array, sliding_window: int | None) -> jax.Array:
    """The one mask rule: key visible iff 0 ≤ k_pos ≤ q_pos and q_pos − k_pos < sliding_window
    (positions broadcast against each other; k_pos −1 = empty cache slot)."""
    mask = (k_pos >= 0) & (k_pos <= q_pos)
    if sliding_window is not None:
        mask = mask & (q_pos - k_pos < sliding_window)
    return mask


def _score_mask(num_queries: int, num_keys: int, causal: bool, sliding_window: int | None):
    """[T, S] bool visibility of key s to query t (None = all visible)."""
    if not causal:
        return None
    return _visible(jnp.arange(num_queries)[:, None], jnp.arange(num_keys)[None, :], sliding_window)


def _dense_probs(q: jax.Array, k: jax.Array, causal: bool, sliding_window: int | None) -> jax.Array:
    """Head-major q [B, H, T, Dh], k [B, H, S, Dh] → softmax probabilities [B, H, T, S] float32."""
    scores = jnp.einsum("bhtd,bhsd->bhts", q, k, preferred_element_type=jnp.float32)
    scores = scores * (q.shape[-1] ** -0.5)
    mask = _score_mask(q.shape[2], k.shape[2], causal, sliding_window)
    if mask is not None:
        scores = jnp.where(mask, scores, -jnp.inf)
    return jax.nn.softmax(scores, axis=-1)


def _dense_forward(q, k, v, causal, sliding_window):
    probs = _dense_probs(q, k, causal, sliding_window)
    return jnp.einsum("bhts,bhsd->bhtd", probs.astype(v.dtype), v), probs


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def _dense_attention_head_major(q, k, v, causal, sliding_window):
    return _dense_forward(q, k, v, causal, sliding_window)[0]


def _dense_attention_fwd(q, k, v, causal, sliding_window):
    out, probs = _dense_forward(q, k, v, causal, sliding_window)
    return out, (q, k, v, probs, out)


def _dense_attention_bwd(causal, sliding_window, residuals, d_out):
    # FlashAttention's identity: Σ_s dP·P = Σ_d dO·O, a reduction over Dh instead of over the keys.
    q, k, v, probs, out = residuals
    d_v = jnp.einsum("bhts,bhtd->bhsd", probs.astype(d_out.dtype), d_out)
    d_probs = jnp.einsum("bhtd,bhsd->bhts", d_out, v, preferred_element_type=jnp.float32)
    row_dot = jnp.sum(d_out.astype(jnp.float32) * out.astype(jnp.float32), axis=-1, keepdims=True)
    d_scores = (probs * (d_probs - row_dot) * (q.shape[-1] ** -0.5)).astype(q.dtype)
    d_q = jnp.einsum("bhts,bhsd->bhtd", d_scores, k)
    d_k = jnp.einsum("bhts,bhtd->bhsd", d_scores, q)
    return d_q.astype(q.dtype), d_k.astype(k.dtype), d_v.astype(v.dtype)


_dense_attention_head_major.defvjp(_dense_attention_fwd, _dense_attention_bwd)


def dense_attention(
    q: jax.Array, k: jax.Array, v: jax.Array, causal: bool = True, sliding_window: int | None = None
) -> jax.Array:
    """Attention with materialised scores: q [B, T, H, Dh], k, v [B, S, H, Dh] → [B, T, H, Dh].

    Causal keys are the queries' own positions (S == T); ``sliding_window`` W keeps keys
    p−W < s ≤ p. Computed head-major ([B, H, T, Dh], one contiguous matrix per head) with a
    hand-written VJP that reuses the saved probabilities: on XLA:CPU the small-config train
    step ran ~1.25× faster (interleaved in one process, README) than with
    ``jax.nn.dot_product_attention``'s XLA path, whose [B, T, H, Dh] batched matmuls and
    softmax-backward reductions over the keys are slow there. Softmax in float32.
    """
    swap = functools.partial(jnp.swapaxes, axis1=1, axis2=2)
    out = _dense_attention_head_major(swap(q), swap(k), swap(v), causal, sliding_window)
    return swap(out).astype(q.dtype)


def init_kv_cache(batch: int, cache_len: int, heads: int, head_dim: int, dtype: Dtype = jnp.float32) -> dict:
    """An empty self-attention cache: k, v [B, C, H, Dh] zeros, positions [B, C] int32 = −1."""
    return {
        "k": jnp.zeros((batch, cache_len, heads, head_dim), dtype),
        "v": jnp.zeros((batch, cache_len, heads, head_dim), dtype),
        "positions": jnp.full((batch, cache_len), -1, jnp.int32),
    }


def update_kv_cache(cache: dict, k: jax.Array, v: jax.Array, positions: jax.Array) -> dict:
    """Write T new entries into a ring-buffer cache at slots ``positions % C``.

    k, v: [B, T, H, Dh]; positions: [B, T] int32. Exact for attention when T ≤ C and the
    sliding window W satisfies W + T − 1 ≤ C (no entry a new query still needs is overwritten).
    """
    cache_len = cache["k"].shape[1]
    slots = positions % cache_len  # [B, T]
    rows = jnp.arange(k.shape[0])[:, None]
    return {
        "k": cache["k"].at[rows, slots].set(k.astype(cache["k"].dtype)),
        "v": cache["v"].at[rows, slots].set(v.astype(cache["v"].dtype)),
        "positions": cache["positions"].at[rows, slots].set(positions.astype(jnp.int32)),
    }


class SelfAttention(nn.Module):
    """Multi-head self-attention with RoPE; causal (decoder) or bidirectional (encoder).

    Parameters: ``qkv`` [3, D, H, Dh] ("embed", "heads", "kv"), ``out`` [H, Dh, D].
    """

    width: int
    heads: int
    causal: bool = True
    use_rope: bool = True
    rope_theta: float = 10000.0
    dtype: Dtype = jnp.float32
    param_dtype: Dtype = jnp.float32
    attention_impl: str | None = None  # jax.nn.dot_product_attention implementation

    def setup(self):
        head_dim = self.width // self.heads
        self.qkv = logical_param(
            self,
            "qkv",
            _fan_in_init(1, (2, 3)),
            (3, self.width, self.heads, head_dim),
            (None, "embed", "heads", "kv"),
            self.param_dtype,
        )
        self.out = logical_param(
            self,
            "out",
            _fan_in_init((0, 1), 2),
            (self.heads, head_dim, self.width),
            ("heads", "kv", "embed"),
            self.param_dtype,
        )

    def project_qkv(
        self, x: jax.Array, positions: jax.Array | None
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """x [B, T, D], positions [B, T] int32 (ignored without RoPE) → q, k, v [B, T, H, Dh]."""
        q, k, v = project_each("btd,dhk->bthk", x.astype(self.dtype), self.qkv.astype(self.dtype))
        if self.use_rope:
            q, k = rope(q, positions, self.rope_theta), rope(k, positions, self.rope_theta)
        return q, k, v

    def project_out(self, o: jax.Array) -> jax.Array:
        """o [B, T, H, Dh] → [B, T, D]."""
        return project("bthk,hkd->btd", o.astype(self.dtype), self.out.astype(self.dtype))

    def __call__(
        self,
        x: jax.Array,
        positions: jax.Array | None = None,
        *,
        sliding_window: int | None = None,
        cache: dict | None = None,
    ):
        """Full pass: x [B, T, D] → [B, T, D]; the rows are their own causal sequence 0..T−1.

        ``positions`` [B, T] int32 are the absolute positions used by RoPE. With ``cache``
        (from :func:`init_kv_cache`) the T new tokens are first written into the cache at
        ``positions`` and then attend to everything in it (position-masked); returns
        (y, new_cache).
        """
        q, k, v = self.project_qkv(x, positions)
        if cache is None:
            o = attend(
                q, k, v, causal=self.causal, sliding_window=sliding_window, implementation=self.attention_impl
            )
            return self.project_out(o)
        cache = update_kv_cache(cache, k, v, positions)
        o = attend(
            q,
            cache["k"].astype(q.dtype),
            cache["v"].astype(q.dtype),
            positions,
            cache["positions"],
            sliding_window=sliding_window,
        )
        return self.project_out(o), cache


class CrossAttention(nn.Module):
    """Multi-head attention from x [B, T, D] to condition tokens [B, M, Dc] (no mask, no RoPE).

    Parameters: ``q`` [D, H, Dh], ``kv`` [2, Dc, H, Dh], ``out`` [H, Dh, D].
    """

    width: int
    cond_width: int
    heads: int
    dtype: Dtype = jnp.float32
    param_dtype: Dtype = jnp.float32
    attention_impl: str | None = None  # jax.nn.dot_product_attention implementation

    def setup(self):
        head_dim = self.width // self.heads
        self.q = logical_param(
            self,
            "q",
            _fan_in_init(0, (1, 2)),
            (self.width, self.heads, head_dim),
            ("embed", "heads", "kv"),
            self.param_dtype,
        )
        self.kv = logical_param(
            self,
            "kv",
            _fan_in_init(1, (2, 3)),
            (2, self.cond_width, self.heads, head_dim),
            (None, "embed", "heads", "kv"),
            self.param_dtype,
        )
        self.out = logical_param(
            self,
            "out",
            _fan_in_init((0, 1), 2),
            (self.heads, head_dim, self.width),
            ("heads", "kv", "embed"),
            self.param_dtype,
        )

    def project_kv(self, cond: jax.Array) -> tuple[jax.Array, jax.Array]:
        """cond [B, M, Dc] → k, v [B, M, H, Dh]: computed once per sequence when sampling."""
        return project_each("bmc,chk->bmhk", cond.astype(self.dtype), self.kv.astype(self.dtype))

    def __call__(self, x: jax.Array, cond) -> jax.Array:
        """x [B, T, D]; cond: tokens [B, M, Dc] or a precomputed (k, v) pair → [B, T, D]."""
        k, v = cond if isinstance(cond, tuple) else self.project_kv(cond)
        q = project("btd,dhk->bthk", x.astype(self.dtype), self.q.astype(self.dtype))
        o = attend(q, k.astype(q.dtype), v.astype(q.dtype), causal=False, implementation=self.attention_impl)
        return project("bthk,hkd->btd", o, self.out.astype(self.dtype))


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
            self, "wi", _fan_in_init(1, 2), (n_in, width, hidden), (None, "embed", "mlp"), self.param_dtype
        )
        wo = logical_param(
            self, "wo", _fan_in_init(0, 1), (hidden, width), ("mlp", "embed"), self.param_dtype
        )
        x = x.astype(self.dtype)
        if self.kind == "swiglu":
            gate, up = project_each("btd,df->btf", x, wi.astype(self.dtype))
            h = swiglu(gate, up)
        elif self.kind == "gelu":
            h = nn.gelu(project("btd,df->btf", x, wi[0].astype(self.dtype)))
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
    attention_impl: str | None = None  # jax.nn.dot_product_attention implementation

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
    ):
        """x [B, T, D] → [B, T, D]; cond: [B, M, Dc] tokens or this block's (k, v).

        ``sliding_window`` is positional (static argnum 4 under ``cfg.remat``).

        With ``cache`` returns (y, new_cache) — see :meth:`SelfAttention.__call__`.
        """
        x = constrain(x, ACT_AXES)
        h = self.self_norm(x)
        if cache is None:
            x = x + self.self_attn(h, positions, sliding_window=sliding_window)
        else:
            a, cache = self.self_attn(h, positions, sliding_window=sliding_window, cache=cache)
            x = x + a
        x = x + self.cross_attn(self.cross_norm(x), cond)
        x = x + self.mlp_block(self.mlp_norm(x))
        x = constrain(x, ACT_AXES)
        return x if cache is None else (x, cache)


class EncoderBlock(nn.Module):
    """Pre-norm encoder block: (cross-attention to points | bidirectional self-attention) → MLP."""

    width: int
    heads: int
    cross: bool = False
    mlp: str = "gelu"
    mlp_ratio: float = 4.0
    dtype: Dtype = jnp.float32
    param_dtype: Dtype = jnp.float32
    attention_impl: str | None = None  # jax.nn.dot_product_attention implementation

    @nn.compact
    def __call__(self, x: jax.Array, context: jax.Array | None = None) -> jax.Array:
        """x [B, M, D] (queries); context [B, P, D] (point features, cross blocks only)."""
        kw = dict(dtype=self.dtype, param_dtype=self.param_dtype)
        x = constrain(x, ("batch", "latents", "embed"))
        h = RMSNorm(name="attn_norm", **kw)(x)
        if self.cross:
            ctx = RMSNorm(name="context_norm", **kw)(context)
            attn = CrossAttention(
                self.width, self.width, self.heads, name="attn", attention_impl=self.attention_impl, **kw
            )
            x = x + attn(h, ctx)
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
