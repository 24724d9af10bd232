"""Point-cloud encoder (Hunyuan3D ShapeVAE-style), trained from scratch.

points [B, P, 6] (xyz, normal) → Fourier features (``num_freqs`` log-spaced frequencies
+ the input, per coordinate) → linear to ``width`` → ``num_latents`` query tokens that
cross-attend to all (optionally subsampled) point features → ``num_layers``
bidirectional self-attention blocks (``layer{i}``; with ``scan_layers`` one ``nn.scan`` named
``layers`` whose parameters are stacked, leading axis "layers") → RMSNorm → cond [B, M, width].

Queries (``query_sampling``): ``fps`` — farthest-point-sampled input points (Hunyuan3D;
starts at point 0, deterministic); ``random`` — a fixed, seeded subset of point indices,
the same for every example (the data pipeline samples points i.i.d. per example, so
this is a uniform random subset); ``learned`` — ``num_latents`` learned vectors.
"""

from __future__ import annotations

import functools

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from sato_jax.model.attention import AttentionKernel
from sato_jax.model.blocks import EncoderBlock, ScannedEncoderBlock, remat_block, scan_block
from sato_jax.model.config import EncoderConfig
from sato_jax.model.norms import RMSNorm
from sato_jax.model.projection import DENSE_INIT, Dense, layer_param, logical_param, project


def fourier_features(points: jax.Array, num_freqs: int) -> jax.Array:
    """points [B, P, C] float → [B, P, C·(2F+1)] float32: (x, sin(2^i π x), cos(2^i π x))."""
    x = points.astype(jnp.float32)
    freqs = (2.0 ** jnp.arange(num_freqs, dtype=jnp.float32)) * jnp.pi  # [F]
    angles = (x[..., None] * freqs).reshape(*x.shape[:-1], -1)  # [B, P, C·F]
    return jnp.concatenate([x, jnp.sin(angles), jnp.cos(angles)], axis=-1)


def fixed_subset(num_points: int, count: int, seed: int) -> np.ndarray:
    """``count`` distinct indices of [0, num_points), sorted, from a seeded permutation (static)."""
    if count > num_points:
        raise ValueError(f"cannot pick {count} points out of {num_points}")
    rng = np.random.default_rng(seed)
    return np.sort(rng.permutation(num_points)[:count]).astype(np.int32)


def farthest_point_indices(xyz: jax.Array, count: int) -> jax.Array:
    """Farthest-point sampling. xyz [B, P, 3] → indices [B, count] int32, starting at point 0."""
    xyz = jax.lax.stop_gradient(xyz.astype(jnp.float32))
    batch = xyz.shape[0]

    def step(carry, _):
        min_dist, last = carry
        last_xyz = jnp.take_along_axis(xyz, last[:, None, None], axis=1)  # [B, 1, 3]
        min_dist = jnp.minimum(min_dist, jnp.sum((xyz - last_xyz) ** 2, axis=-1))
        nxt = jnp.argmax(min_dist, axis=-1).astype(jnp.int32)
        return (min_dist, nxt), last

    init = (jnp.full(xyz.shape[:2], jnp.inf, jnp.float32), jnp.zeros((batch,), jnp.int32))
    _, picked = jax.lax.scan(step, init, None, length=count)
    return picked.T  # [B, count]


class PointEncoder(nn.Module):
    """points [B, P, 6] float32 → condition tokens [B, num_latents, width] (compute dtype)."""

    cfg: EncoderConfig
    dtype: jnp.dtype = jnp.float32
    param_dtype: jnp.dtype = jnp.float32
    remat: str | bool = "none"  # per-block rematerialisation policy (cfg.model.remat)
    scan_layers: bool = False  # the self-attention layers as one nn.scan, params "layers" (cfg.model)
    attention_impl: AttentionKernel | str | None = None  # see attention.attend

    @nn.compact
    def __call__(self, points: jax.Array) -> jax.Array:
        cfg = self.cfg
        if points.ndim != 3 or points.shape[-1] != 6:
            raise ValueError(f"points must be [B, P, 6] (xyz, normal), got shape {points.shape}")
        num_points = points.shape[1]
        kw = dict(dtype=self.dtype, param_dtype=self.param_dtype)
        if cfg.query_sampling != "learned" and cfg.num_latents > num_points:
            raise ValueError(
                f"encoder.query_sampling={cfg.query_sampling!r} needs at least num_latents="
                f"{cfg.num_latents} points, got {num_points}"
            )
        if cfg.max_input_points and num_points > cfg.max_input_points:
            points = points[:, fixed_subset(num_points, cfg.max_input_points, cfg.subsample_seed + 1)]
        feats = fourier_features(points, cfg.num_freqs)  # [B, P', C]
        if cfg.cross_head_groups > 1:
            # The cross block projects (and normalises) the points inside each head group's step:
            # the [B, P', D] point features are never held whole. Queries: the projected rows.
            point_kernel = layer_param(
                "point_proj", "kernel", DENSE_INIT, (feats.shape[-1], cfg.width), ("fourier", "embed"),
                self.param_dtype,
            )  # fmt: skip

            def point_features(rows):
                return project("...d,df->...f", rows.astype(self.dtype), point_kernel.astype(self.dtype))

            x, context = feats, (feats, point_kernel)
        else:
            point_features = Dense(cfg.width, ("fourier", "embed"), name="point_proj", **kw)
            x = point_features(feats)  # [B, P', D]
            context = (x,)
        if cfg.query_sampling == "learned":
            latents = logical_param(
                self,
                "latents",
                nn.initializers.normal(1.0),
                (cfg.num_latents, cfg.width),
                ("latents", "embed"),
                self.param_dtype,
            )
            queries = jnp.broadcast_to(latents.astype(self.dtype), (x.shape[0],) + latents.shape)
        elif cfg.query_sampling == "random":
            queries = x[:, fixed_subset(x.shape[1], cfg.num_latents, cfg.subsample_seed)]
        else:  # fps
            idx = farthest_point_indices(points[..., :3], cfg.num_latents)
            queries = jnp.take_along_axis(x, idx[..., None], axis=1)
        if cfg.cross_head_groups > 1 and cfg.query_sampling != "learned":
            queries = point_features(queries)  # x holds the Fourier features: project the picked rows
        layer_kw = dict(mlp=cfg.mlp, mlp_ratio=cfg.mlp_ratio, attention_impl=self.attention_impl, **kw)
        block = functools.partial(remat_block(EncoderBlock, self.remat), cfg.width, cfg.heads, **layer_kw)
        h = block(cross=True, cross_head_groups=cfg.cross_head_groups, name="cross")(queries, *context)
        if self.scan_layers and cfg.num_layers:
            scanned = scan_block(remat_block(ScannedEncoderBlock, self.remat), cfg.num_layers, 0)
            h, _ = scanned(cfg.width, cfg.heads, cross=False, name="layers", **layer_kw)(h)
        else:
            for i in range(cfg.num_layers):
                h = block(cross=False, name=f"layer{i}")(h)
        return RMSNorm(name="out_norm", **kw)(h)
