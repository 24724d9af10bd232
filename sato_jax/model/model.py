"""The full model: point encoder + hourglass decoder, exposed as pure functions.

``init, apply = create(cfg.model)``:

* ``params = init(rng, tokens, points)`` — tokens [B, L] int32, points [B, P, 6] float32;
  returns a plain (unboxed) pytree ``{"encoder": ..., "decoder": ...}`` of arrays in
  ``cfg.param_dtype``;
* ``logits = apply(params, tokens, points, *, sliding_window=None)`` — [B, L, V] float32,
  logits at t predict token t+1; any L ≥ 1;
* packed rows (``data.pack``: several meshes per row): ``apply(params, tokens, points,
  segment_ids=segment_ids)`` with points [B, S, P, 6] (one cloud per segment slot) and
  segment_ids [B, L] int32 (0 = padding, s + 1 = slot s; segments start at multiples of
  ``prod(shortening)``); each segment's logits equal the unpacked forward of that mesh alone.

:func:`build` returns those plus ``encode_points(params, points) -> cond [B, M, Dc]`` and
``decode_tokens(params, tokens, cond, *, sliding_window=None) -> logits`` so the sampler
encodes once and decodes many times; ``module`` is the linen module (for
``module.apply({"params": params}, ..., method=...)``).
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from sato_jax.model.config import ModelConfig, config_key
from sato_jax.model.encoder import PointEncoder
from sato_jax.model.hourglass import HourglassDecoder, SlidingWindow, attention_kernel, dtype_of


class SatoModel(nn.Module):
    """Point-cloud encoder + hourglass decoder (SPEC §4)."""

    cfg: ModelConfig

    def setup(self):
        cfg = self.cfg
        self.encoder = PointEncoder(
            cfg.encoder,
            dtype=dtype_of(cfg.compute_dtype),
            param_dtype=dtype_of(cfg.param_dtype),
            remat=cfg.remat,
            scan_layers=cfg.scan_layers,
            attention_impl=attention_kernel(cfg),
        )
        self.decoder = HourglassDecoder(cfg, cond_width=cfg.encoder.width)

    def encode(self, points: jax.Array) -> jax.Array:
        with jax.named_scope("encoder"):  # profile names only; the numerics are the same
            return self.encoder(points)

    def decode(self, tokens: jax.Array, cond: jax.Array, sliding_window: SlidingWindow = None) -> jax.Array:
        return self.decoder(tokens, cond, sliding_window)

    def __call__(
        self,
        tokens: jax.Array,
        points: jax.Array,
        sliding_window: SlidingWindow = None,
        segment_ids: jax.Array | None = None,
    ) -> jax.Array:
        if segment_ids is None:
            return self.decode(tokens, self.encode(points), sliding_window)
        # Packed rows: one cloud per segment slot, [B, S, P, 6] → condition tokens [B, S·M, Dc].
        batch, slots = points.shape[:2]
        cond = self.encode(points.reshape(batch * slots, *points.shape[2:]))
        cond = cond.reshape(batch, slots * cond.shape[1], cond.shape[2])
        per_slot = cond.shape[1] // slots
        cond_segments = jnp.repeat(jnp.arange(1, slots + 1, dtype=jnp.int32), per_slot)[None]
        return self.decoder(tokens, cond, sliding_window, segment_ids, cond_segments)


class ModelFunctions(NamedTuple):
    init: Callable[..., Any]
    apply: Callable[..., jax.Array]
    encode_points: Callable[..., jax.Array]
    decode_tokens: Callable[..., jax.Array]
    module: SatoModel


def _check_tokens(tokens: Any) -> None:
    shape = jnp.shape(tokens)
    if len(shape) != 2 or shape[1] < 1:
        raise ValueError(f"tokens must be [B, L] with L >= 1, got shape {shape}")
    if not jnp.issubdtype(jnp.result_type(tokens), jnp.integer):
        raise ValueError(f"tokens must be integer ids, got dtype {jnp.result_type(tokens)}")


def _check_points(points: Any, batch: int | None = None) -> None:
    shape = jnp.shape(points)
    if len(shape) != 3 or shape[-1] != 6:
        raise ValueError(f"points must be [B, P, 6] (xyz, normal), got shape {shape}")
    if batch is not None and shape[0] != batch:
        raise ValueError(f"points batch {shape[0]} != tokens batch {batch}")


def _check_packed(tokens: Any, points: Any, segment_ids: Any, align: int) -> None:
    """Packed rows: points [B, S, P, 6] and segment_ids [B, L] int in [0, S], every segment
    starting at a multiple of ``align`` = prod(shortening) (value checks only when concrete)."""
    shape, seg_shape = jnp.shape(points), jnp.shape(segment_ids)
    if len(shape) != 4 or shape[-1] != 6 or shape[0] != jnp.shape(tokens)[0]:
        raise ValueError(
            f"packed rows need points [B, S, P, 6] (one cloud per segment slot) with B = {jnp.shape(tokens)[0]}, "
            f"got shape {shape}"
        )
    if seg_shape != jnp.shape(tokens):
        raise ValueError(f"segment_ids must have the tokens' shape {jnp.shape(tokens)}, got {seg_shape}")
    if not jnp.issubdtype(jnp.result_type(segment_ids), jnp.integer):
        raise ValueError(f"segment_ids must be integers, got dtype {jnp.result_type(segment_ids)}")
    if isinstance(segment_ids, jax.core.Tracer):
        return
    values = np.asarray(segment_ids)
    if values.min() < 0 or values.max() > shape[1]:
        raise ValueError(
            f"segment_ids must lie in [0, {shape[1]}] (0 = padding, s + 1 = slot s of {shape[1]}), "
            f"got values in [{values.min()}, {values.max()}]"
        )
    # A segment starting inside a pooling group would share that group's inner token with the
    # previous one, and the upsampling would carry it back into both: refuse it by position.
    previous = np.pad(values, ((0, 0), (1, 0)))[:, :-1]
    starts = (values != 0) & (values != previous)
    misaligned = np.argwhere(starts & (np.arange(values.shape[1]) % align != 0))
    if len(misaligned):
        row, pos = (int(i) for i in misaligned[0])
        raise ValueError(
            f"segment_ids: every segment must start at a multiple of prod(shortening) = {align}; "
            f"segment {int(values[row, pos])} of row {row} starts at position {pos}"
        )


def _check_token_range(tokens: Any, vocab_size: int) -> None:
    """Out-of-range ids would silently gather a clamped row; refuse them when values are known."""
    if isinstance(tokens, jax.core.Tracer):
        return
    values = np.asarray(tokens)  # host-side: never staged into an enclosing trace
    lo, hi = int(values.min()), int(values.max())
    if lo < 0 or hi >= vocab_size:
        raise ValueError(f"tokens must lie in [0, {vocab_size}), got values in [{lo}, {hi}]")


def _static_window(sliding_window: SlidingWindow) -> SlidingWindow:
    """A hashable sliding-window spec (jit static argument)."""
    if sliding_window is None or isinstance(sliding_window, int):
        return sliding_window
    return tuple(sliding_window)


class _ConfigByValue:
    """A model config compared and hashed by its values (:func:`config_key`), for the build memo."""

    def __init__(self, cfg: ModelConfig):
        self.cfg, self.key = cfg, config_key(cfg)

    def __hash__(self) -> int:
        return hash(self.key)

    def __eq__(self, other) -> bool:
        return isinstance(other, _ConfigByValue) and self.key == other.key


def build(cfg: ModelConfig) -> ModelFunctions:
    """All pure functions of the model for config ``cfg`` (see module docstring).

    Each is a thin Python wrapper (input checks naming the bad input) around a jitted
    function, so calling them eagerly is fast and calling them under an outer ``jit`` is
    the same computation. Equal configs get the same functions (a small memo keyed on the
    config's values), so their jitted programs are traced and compiled once per process.
    """
    return _build(_ConfigByValue(cfg))


@functools.lru_cache(maxsize=32)
def _build(by_value: _ConfigByValue) -> ModelFunctions:
    cfg = copy.deepcopy(by_value.cfg)  # a snapshot: later edits of the caller's config key other builds
    module = SatoModel(cfg)

    @jax.jit
    def _init(rng, tokens, points):
        return nn.unbox(module.init(rng, tokens, points))["params"]

    @functools.partial(jax.jit, static_argnames=("sliding_window",))
    def _apply(params, tokens, points, sliding_window, segment_ids):
        return module.apply({"params": params}, tokens, points, sliding_window, segment_ids)

    @jax.jit
    def _encode(params, points):
        return module.apply({"params": params}, points, method=SatoModel.encode)

    @functools.partial(jax.jit, static_argnames=("sliding_window",))
    def _decode(params, tokens, cond, sliding_window):
        return module.apply({"params": params}, tokens, cond, sliding_window, method=SatoModel.decode)

    def init(rng: jax.Array, tokens: jax.Array, points: jax.Array) -> Any:
        _check_tokens(tokens)
        _check_points(points, jnp.shape(tokens)[0])
        return _init(rng, jnp.asarray(tokens, jnp.int32), jnp.asarray(points, jnp.float32))

    def apply(
        params: Any,
        tokens: jax.Array,
        points: jax.Array,
        *,
        sliding_window: SlidingWindow = None,
        segment_ids: jax.Array | None = None,
    ):
        _check_tokens(tokens)
        if segment_ids is None:
            _check_points(points, jnp.shape(tokens)[0])
        else:
            _check_packed(tokens, points, segment_ids, math.prod(cfg.shortening))
            segment_ids = jnp.asarray(segment_ids, jnp.int32)
        _check_token_range(tokens, cfg.vocab_size)
        return _apply(
            params,
            jnp.asarray(tokens, jnp.int32),
            jnp.asarray(points, jnp.float32),
            _static_window(sliding_window),
            segment_ids,
        )

    def encode_points(params: Any, points: jax.Array) -> jax.Array:
        _check_points(points)
        return _encode(params, jnp.asarray(points, jnp.float32))

    def decode_tokens(
        params: Any, tokens: jax.Array, cond: jax.Array, *, sliding_window: SlidingWindow = None
    ):
        _check_tokens(tokens)
        _check_token_range(tokens, cfg.vocab_size)
        return _decode(params, jnp.asarray(tokens, jnp.int32), cond, _static_window(sliding_window))

    return ModelFunctions(init, apply, encode_points, decode_tokens, module)


def create(cfg: ModelConfig) -> tuple[Callable[..., Any], Callable[..., jax.Array]]:
    """``init, apply = create(cfg)`` — the public API (see module docstring)."""
    fns = build(cfg)
    return fns.init, fns.apply


def example_inputs(
    cfg: ModelConfig, batch: int = 1, length: int | None = None, num_points: int | None = None
):
    """ShapeDtypeStructs of (tokens [B, L] int32, points [B, P, 6] float32) valid for ``cfg``."""
    length = length or math.prod(cfg.shortening)
    num_points = num_points or max(cfg.encoder.num_latents, cfg.encoder.max_input_points, 1)
    return (
        jax.ShapeDtypeStruct((batch, length), jnp.int32),
        jax.ShapeDtypeStruct((batch, num_points, 6), jnp.float32),
    )


def abstract_params(cfg: ModelConfig) -> Any:
    """Boxed abstract variables (``nn.LogicallyPartitioned`` of ShapeDtypeStructs), no allocation."""
    tokens, points = example_inputs(cfg)
    return jax.eval_shape(SatoModel(cfg).init, jax.random.key(0), tokens, points)["params"]


def param_shapes(cfg: ModelConfig) -> Any:
    """Pytree matching ``params`` of ShapeDtypeStructs (via ``jax.eval_shape``)."""
    return nn.unbox(abstract_params(cfg))


def param_logical_axes(cfg: ModelConfig) -> Any:
    """Pytree matching ``params`` whose leaves are PartitionSpecs of logical axis names."""
    return nn.get_partition_spec(abstract_params(cfg))
