"""Cached (step-by-step) hourglass decoding with the model's own blocks and parameters.

``dec = CachedDecoder(cfg.model)`` holds only the config and the linen module; its methods are
pure functions of (params, cache, ...) built on the decoder's pieces (``embed_tokens``,
``DecoderBlock`` with ``cache=``, ``Shorten.pool``, ``Upsample.expand``, ``logits``), so the
cached pass computes exactly what the full forward computes: both run the one depth walk
``sato_jax.model.hourglass.walk_depths``, here with a prefill and a one-token-step ``DepthPass``:

* :meth:`start` — encode the points once, precompute every block's cross-attention K/V, allocate;
* :meth:`prefill` — run a prompt [B, L0] (BOS, or a given prefix) through every depth at once,
  filling the caches; returns the logits that predict token L0;
* :meth:`decode_step` — ``(params, cache, token [B], phase) -> (logits [B, V], cache)``: one outer
  token. ``phase = position % prod(k)`` is a *static* int that fixes which depths run (depth d
  runs when ``phase % P_d == 0``), so a super-step of prod(k) tokens is a fixed program and the
  sampler scans over super-steps with no data-dependent branch.
* :meth:`forced_logits` — teacher-forced logits of a whole sequence through prefill + the static
  step schedule (tests, benchmarks).

None is jitted here: callers jit them with ``spec`` / ``phase`` / ``prompt_len`` static. Params of
either layout (``model.scan_layers``) are accepted; stacked ones are sliced into blocks inside
each call, so callers that loop (``Sampler.generate``) unstack them once up front.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from sato_jax.model import layer_stacking
from sato_jax.model.config import ModelConfig
from sato_jax.model.hourglass import depth_positions, walk_depths
from sato_jax.model.kv_cache import init_kv_cache, update_kv_cache
from sato_jax.model.model import SatoModel
from sato_jax.sampling.cache import CacheSpec, empty_cache


def _cond_kv_method(model, points):
    """points [B, P, 6] → per level, per block: (k, v) [B, M, H, Dh] of the condition tokens."""
    cond = model.encode(points)
    return tuple(tuple(block.cond_kv(cond) for block in level) for level in model.decoder.blocks)


def _prefill_block(block, x, positions, cond_kv, window, ring):
    """Run one block over T tokens with a fresh T-slot cache, then keep the last C in the ring."""
    batch, length = x.shape[:2]
    heads, head_dim = ring["k"].shape[2:]
    scratch = init_kv_cache(batch, length, heads, head_dim, ring["k"].dtype)
    y, scratch = block(x, positions, cond_kv, window, cache=scratch)
    keep = min(length, ring["k"].shape[1])
    ring = update_kv_cache(
        ring, scratch["k"][:, -keep:], scratch["v"][:, -keep:], scratch["positions"][:, -keep:]
    )
    return y, ring


def _step_block(block, x, positions, cond_kv, window, ring):
    """Run one block over new tokens, attending to (and writing into) its ring buffer."""
    return block(x, positions, cond_kv, window, cache=ring)


class _CachedPass:
    """A :class:`~sato_jax.model.hourglass.DepthPass` over the cache state (mutable lists).

    Every block of a level runs through ``run_block`` (set by the subclass) with its
    cross-attention K/V and its ring.
    """

    def __init__(self, dec, spec: CacheSpec, state: dict):
        self.dec, self.spec, self.state = dec, spec, state

    def blocks(self, level: int, depth: int, x, positions):
        rings, cond = self.state["kv"][level], self.state["cond"][level]
        for j, block in enumerate(self.dec.blocks[level]):
            x, rings[j] = self.run_block(block, x, positions, cond[j], self.spec.windows[depth], rings[j])
        return x


class _PrefillPass(_CachedPass):
    """Tokens 0..T−1 of every depth at once (T need not be a multiple of k): fills the caches.

    ``pool`` keeps the last k−1 outputs of level d (outer positions T−k+1 .. T−1), ``up`` the
    upsampled vectors of the last (possibly partial) inner token.
    """

    run_block = staticmethod(_prefill_block)

    def positions(self, depth: int, x):
        return depth_positions(x)

    def shorten(self, depth: int, x):
        length, k = x.shape[1], self.spec.shortening[depth]
        front = jnp.pad(x, ((0, 0), (k - 1, 0), (0, 0)))
        self.state["pool"][depth] = front[:, length : length + k - 1]  # outer positions T−k+1 .. T−1
        inner_len = -(-length // k)
        padded = jnp.pad(x, ((0, 0), (0, inner_len * k - length), (0, 0)))
        return self.dec.shorten[depth](padded)

    def upsample(self, depth: int, x, inner):
        batch, length, width = x.shape
        expanded = self.dec.upsample[depth].expand(inner)  # [B, J, k, D]
        self.state["up"][depth] = expanded[:, -1]
        return x + expanded.reshape(batch, -1, width)[:, :length].astype(x.dtype)


class _StepPass(_CachedPass):
    """One outer token x [B, 1, D] at outer ``position``; the static ``phase`` fixes which depths run.

    At depth d the token is number r = (phase // P_d) % k of its group; r == 0 completes an
    inner token (pooled from ``pool`` and this token), whose expansion replaces ``up``.
    """

    run_block = staticmethod(_step_block)

    def __init__(self, dec, spec: CacheSpec, state: dict, phase: int, position):
        super().__init__(dec, spec, state)
        self.phase, self.position = phase, position

    def _index_in_group(self, depth: int) -> int:
        return (self.phase // self.spec.stride(depth)) % self.spec.shortening[depth]

    def positions(self, depth: int, x):
        return jnp.full((x.shape[0], 1), self.position // self.spec.stride(depth), jnp.int32)

    def shorten(self, depth: int, x):
        group = jnp.concatenate([self.state["pool"][depth], x], axis=1)  # [B, k, D]: outer t−k+1 .. t
        self.state["pool"][depth] = group[:, 1:]
        if self._index_in_group(depth):
            return None
        return self.dec.shorten[depth].pool(group[:, None])  # [B, 1, D]

    def upsample(self, depth: int, x, inner):
        if inner is not None:
            self.state["up"][depth] = self.dec.upsample[depth].expand(inner)[:, 0]  # [B, k, D]
        r = self._index_in_group(depth)
        return x + self.state["up"][depth][:, r : r + 1].astype(x.dtype)


def _mutable(cache: dict) -> dict:
    """Cache → per-depth mutable lists (``kv``/``cond`` re-indexed by level inside a depth walk)."""
    return {
        "kv": [list(level) for level in cache["kv"]],
        "cond": cache["cond"],
        "pool": list(cache["pool"]),
        "up": list(cache["up"]),
    }


def _frozen(state: dict, position) -> dict:
    return {
        "position": position,
        "kv": tuple(tuple(level) for level in state["kv"]),
        "pool": tuple(state["pool"]),
        "up": tuple(state["up"]),
        "cond": state["cond"],
    }


def _prefill_method(model, spec: CacheSpec, cache: dict, prompt):
    dec = model.decoder
    state = _mutable(cache)
    x = walk_depths(_PrefillPass(dec, spec, state), len(spec.shortening), 0, dec.embed_tokens(prompt))
    logits = dec.logits(x[:, -1:])[:, 0]
    return logits, _frozen(state, jnp.asarray(prompt.shape[1], jnp.int32))


def _step_method(model, spec: CacheSpec, phase: int, cache: dict, token):
    dec = model.decoder
    state = _mutable(cache)
    position = cache["position"]
    step = _StepPass(dec, spec, state, phase, position)
    x = walk_depths(step, len(spec.shortening), 0, dec.embed_tokens(token[:, None]))
    logits = dec.logits(x)[:, 0]
    return logits, _frozen(state, position + 1)


@dataclasses.dataclass(frozen=True, eq=False)
class CachedDecoder:
    """Pure cached-decoding functions of one model config (see the module docstring)."""

    cfg: ModelConfig

    def __post_init__(self):
        # The sampler never differentiates: remat only changes the module class, not the params.
        # It runs each block with its own KV ring: always the unrolled blocks (model.scan_layers
        # params are unstacked first, ``layer_stacking.unrolled``).
        module = SatoModel(dataclasses.replace(self.cfg, remat=False, scan_layers=False))
        object.__setattr__(self, "module", module)

    def start(self, params, points: jax.Array, spec: CacheSpec) -> dict:
        """points [B, P, 6] float32 → an empty cache with the condition's cross-attention K/V."""
        if points.ndim != 3 or points.shape[0] != spec.batch or points.shape[-1] != 6:
            raise ValueError(f"points must be [{spec.batch}, P, 6], got shape {tuple(points.shape)}")
        params = layer_stacking.unrolled(params, self.cfg)  # a no-op on unrolled params
        cond_kv = self.module.apply({"params": params}, points.astype(jnp.float32), method=_cond_kv_method)
        return empty_cache(self.cfg, spec, cond_kv)

    def prefill(self, params, cache: dict, prompt: jax.Array, spec: CacheSpec):
        """prompt [B, L0] int32 (positions 0..L0−1, into an empty cache) → (logits [B, V] f32, cache)."""
        if prompt.ndim != 2 or prompt.shape[0] != spec.batch or prompt.shape[1] < 1:
            raise ValueError(f"prompt must be [{spec.batch}, L0 >= 1], got shape {tuple(prompt.shape)}")
        if prompt.shape[1] > spec.max_positions:
            raise ValueError(f"prompt length {prompt.shape[1]} exceeds max_positions={spec.max_positions}")
        params = layer_stacking.unrolled(params, self.cfg)
        return self.module.apply(
            {"params": params}, spec, cache, prompt.astype(jnp.int32), method=_prefill_method
        )

    def decode_step(self, params, cache: dict, token: jax.Array, spec: CacheSpec, phase: int):
        """token [B] int32 at outer position ``cache["position"]`` → (logits [B, V] f32, cache).

        ``phase`` (a static int) must equal ``position % spec.superstep``: it selects which depths
        advance, so the step compiles to a fixed program (the caller keeps the schedule).
        """
        params = layer_stacking.unrolled(params, self.cfg)
        return self.module.apply(
            {"params": params}, spec, int(phase), cache, token.astype(jnp.int32), method=_step_method
        )

    def forced_logits(
        self, params, points: jax.Array, tokens: jax.Array, spec: CacheSpec, prompt_len: int = 1
    ) -> tuple[jax.Array, dict]:
        """Teacher-forced logits of tokens [B, L]: prefill ``prompt_len`` tokens, then one step per token.

        The steps run on the sampler's static schedule (a head up to the next super-step boundary,
        a ``lax.scan`` over whole super-steps, a tail). Returns (logits [B, L − prompt_len + 1, V]
        float32 at positions prompt_len−1 .. L−1, final cache). Jit it with ``spec`` and
        ``prompt_len`` static.
        """
        length, period = tokens.shape[1], spec.superstep
        cache = self.start(params, points, spec)
        first, cache = self.prefill(params, cache, tokens[:, :prompt_len], spec)
        outs = [first[:, None]]
        t = prompt_len
        while t < length and t % period:  # head: static phases up to the boundary
            logits, cache = self.decode_step(params, cache, tokens[:, t], spec, t % period)
            outs.append(logits[:, None])
            t += 1
        whole = (length - t) // period
        if whole:

            def superstep(c, block):  # block [P, B]
                got = []
                for r in range(period):
                    logits, c = self.decode_step(params, c, block[r], spec, r)
                    got.append(logits)
                return c, jnp.stack(got, axis=1)  # [B, P, V]

            blocks = tokens[:, t : t + whole * period].T.reshape(whole, period, -1)
            cache, got = jax.lax.scan(superstep, cache, blocks)
            outs.append(jnp.moveaxis(got, 0, 1).reshape(tokens.shape[0], whole * period, -1))
            t += whole * period
        while t < length:  # tail
            logits, cache = self.decode_step(params, cache, tokens[:, t], spec, t % period)
            outs.append(logits[:, None])
            t += 1
        return jnp.concatenate(outs, axis=1), cache
