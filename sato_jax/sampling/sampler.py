"""Jitted batch sampler: chunks of static super-steps inside ``lax.scan``, Python between chunks.

``sampler = Sampler(cfg.model)`` then ``sampler.generate(params, points, ...)`` (see its docstring).

Schedule: after the prompt (length L0) a *head* of ``(−L0) mod P`` steps (``P = prod(k)``) aligns
the position to a super-step boundary; then each chunk is a ``lax.scan`` over ``chunk_tokens / P``
super-steps, each a fixed program of P decode steps with static phases 0..P−1 (the inner depths
run at the phases where they advance), so there is no data-dependent branch. Between chunks Python
updates the progress bar and stops once every row has emitted EOS (or its ``max_tokens``).

Randomness: row ``i`` of a call uses ``fold_in(fold_in(key(seed), first_row + i), position)`` for
the token at ``position`` — a row's tokens depend only on (seed, its row id, its inputs), not on
the batch, the chunk size or the other rows.

Over ~300 lines on purpose: the token filters (top-k / top-p by bisection, the inverse-CDF draw),
the loop state and the chunked driver are one sampler; the grammar, the cache layout and the
cached decoder live in their own modules.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import tqdm

from sato_jax.model.config import ModelConfig, config_key
from sato_jax.sampling import grammar as grammar_lib
from sato_jax.sampling.cache import CacheSpec, make_cache_spec
from sato_jax.sampling.config import DEFAULT_TEMPERATURE, check_sampling_values, check_seed
from sato_jax.sampling.decoder import CachedDecoder
from sato_jax.sampling.serving import serving_params
from sato_jax.tokenizer import vocab


class SamplingParams(NamedTuple):
    """Per-row sampling controls (arrays [B]); see :func:`sampling_params`."""

    temperature: jax.Array  # float32, 0 = greedy
    top_k: jax.Array  # int32, 0 = off
    top_p: jax.Array  # float32, 1 = off
    max_tokens: jax.Array  # int32, tokens to generate after the prompt (EOS included)


def sampling_params(batch: int, *, temperature=DEFAULT_TEMPERATURE, top_k=0, top_p=1.0, max_tokens=1024):
    """Broadcast scalars or per-row sequences to :class:`SamplingParams` of ``batch`` rows (validated)."""

    check_sampling_values(temperature=temperature, top_k=top_k, top_p=top_p, max_tokens=max_tokens)

    def row(value, dtype, name):
        arr = (
            np.broadcast_to(np.asarray(value, dtype), (batch,)) if np.ndim(value) == 0 else np.asarray(value)
        )
        if arr.shape != (batch,):
            raise ValueError(f"{name} must be a scalar or have {batch} entries, got shape {arr.shape}")
        return arr.astype(dtype)

    temp = row(temperature, np.float32, "temperature")
    k = row(top_k, np.int32, "top_k")
    p = row(top_p, np.float32, "top_p")
    m = row(max_tokens, np.int32, "max_tokens")
    return SamplingParams(*(jnp.asarray(a) for a in (temp, k, p, m)))


FILTER_BISECTION_STEPS = 32  # float32 thresholds to within a few ulps of their range
# A chunk is a fixed-length scan: all its steps run even when every row has ended, so a chunk is
# capped at the budget rounded up to this many tokens (a 20,000-token chunk for a 50-token budget
# ran 20,000 steps). Rounding to a bucket rather than to the budget keeps one compiled chunk for
# every budget up to it, as the default chunk has.
CHUNK_BUCKET = 256


def chunk_length(chunk_tokens: int, budget: int, superstep: int) -> int:
    """Decode steps per jitted chunk: ``chunk_tokens``, at most ``budget`` rounded up to
    ``CHUNK_BUCKET``, then rounded up to a whole number of super-steps (``prod(k)`` tokens)."""
    chunk = min(int(chunk_tokens), -(-int(budget) // CHUNK_BUCKET) * CHUNK_BUCKET)
    return max(superstep, -(-chunk // superstep) * superstep)


def _bisect_threshold(scaled: jax.Array, keep_enough) -> jax.Array:
    """Largest logit threshold τ [B] with ``keep_enough(scaled >= τ)`` still true, by bisection.

    ``keep_enough(mask [B, V]) -> [B] bool`` must be monotone (true for lower thresholds). XLA's CPU
    sort is slow (≈1.7 ms per 4864-entry row), 32 masked reductions are much cheaper.
    """
    finite = jnp.isfinite(scaled)
    lo = jnp.min(jnp.where(finite, scaled, jnp.inf), axis=-1)
    hi = jnp.max(jnp.where(finite, scaled, -jnp.inf), axis=-1)

    def body(_, bounds):
        lo, hi = bounds
        mid = lo + (hi - lo) / 2
        ok = keep_enough(scaled >= mid[:, None])
        return jnp.where(ok, mid, lo), jnp.where(ok, hi, mid)

    lo, hi = jax.lax.fori_loop(0, FILTER_BISECTION_STEPS, body, (lo, hi))
    return jnp.where(keep_enough(scaled >= hi[:, None]), hi, lo)


def filter_logits(scaled: jax.Array, top_k: jax.Array, top_p: jax.Array) -> jax.Array:
    """Top-k and top-p (nucleus) filtering of temperature-scaled logits [B, V] (−inf = masked).

    top_k [B] int32 (0 = off): keep the k highest; top_p [B] float32 (1 = off): keep the fewest
    highest-probability tokens whose mass reaches p. Ties at a threshold are all kept.
    """
    probs = jax.nn.softmax(scaled, axis=-1)
    thr_k = _bisect_threshold(scaled, lambda m: jnp.sum(m, axis=-1) >= top_k)
    thr_p = _bisect_threshold(scaled, lambda m: jnp.sum(jnp.where(m, probs, 0.0), axis=-1) >= top_p)
    thr = jnp.maximum(jnp.where(top_k > 0, thr_k, -jnp.inf), jnp.where(top_p < 1.0, thr_p, -jnp.inf))
    return jnp.where(scaled >= thr[:, None], scaled, -jnp.inf)


def categorical_by_cdf(keys: jax.Array, scaled: jax.Array) -> jax.Array:
    """One draw per row from softmax(scaled [B, V]) by inverting the CDF with ONE uniform per row.

    Exact up to float32 rounding of the cumulative sum; −inf entries (probability 0) are never
    drawn. Much cheaper on CPU than ``jax.random.categorical`` (one Gumbel per vocabulary entry).
    """
    top = jnp.max(scaled, axis=-1, keepdims=True)
    weights = jnp.where(jnp.isfinite(scaled), jnp.exp(scaled - top), 0.0)
    cdf = jnp.cumsum(weights, axis=-1)
    u = jax.vmap(lambda k: jax.random.uniform(k, (), jnp.float32))(keys) * cdf[:, -1]
    index = jnp.sum(cdf <= u[:, None], axis=-1).astype(jnp.int32)  # first entry with cdf > u
    index = jnp.minimum(index, scaled.shape[-1] - 1)
    drawn_ok = jnp.take_along_axis(weights, index[:, None], axis=1)[:, 0] > 0
    return jnp.where(drawn_ok, index, jnp.argmax(scaled, axis=-1).astype(jnp.int32))


def sample_tokens(
    logits: jax.Array, allowed: jax.Array, keys: jax.Array, params: SamplingParams, use_filters: bool
) -> jax.Array:
    """logits [B, V] f32, allowed [B, V] bool, keys [B] → tokens [B] int32 (an allowed id per row)."""
    masked = jnp.where(allowed, logits, -jnp.inf)
    greedy = jnp.argmax(masked, axis=-1).astype(jnp.int32)
    temp = params.temperature
    scaled = masked / jnp.where(temp > 0, temp, 1.0)[:, None]
    if use_filters:
        scaled = filter_logits(scaled, params.top_k, params.top_p)
    sampled = categorical_by_cdf(keys, scaled)
    return jnp.where(temp > 0, sampled, greedy)


class LoopState(NamedTuple):
    """The sampler's carry: cache, logits [B, V] predicting the token at ``cache["position"]``,
    grammar state, done [B] bool, generated [] int32 (tokens emitted per row since the prompt),
    budget_bound [B] bool (the budget restricted one of the row's tokens, :func:`grammar.budget_binds`)."""

    cache: dict
    logits: jax.Array
    grammar: grammar_lib.GrammarState
    done: jax.Array
    generated: jax.Array
    budget_bound: jax.Array


class Generation(NamedTuple):
    """Result of :meth:`Sampler.generate`.

    tokens [B, L0 + n] int32: prompt, sampled tokens (EOS included), then PAD; lengths [B]: tokens
    up to and including EOS (or all); ended [B] bool: the row emitted EOS; steps: decode steps run;
    seconds: wall time of the decode loop; compile_seconds: prefill + compilation; prompt_len: L0;
    chunk_times: (tokens, seconds) per jitted run; hit_budget [B] bool: the row's end was set by
    its ``max_tokens`` — it has no EOS (discard-only decoding, or the loop ran out), or the grammar
    had to wind it up (a token class removed so that EOS fits the budget, then the forced EOS): the
    mesh is probably cut short. ``max_tokens`` [B]: the budgets.
    """

    tokens: np.ndarray
    lengths: np.ndarray
    ended: np.ndarray
    steps: int
    seconds: float
    compile_seconds: float
    prompt_len: int
    chunk_times: tuple = ()  # (tokens, seconds) per jitted run, in order
    hit_budget: np.ndarray | None = None
    max_tokens: np.ndarray | None = None

    @property
    def generated_tokens(self) -> int:
        """Tokens produced by all rows (prompts excluded, EOS included)."""
        return int(self.lengths.sum()) - self.prompt_len * len(self.lengths)


def row_keys(seed: int, batch: int, first_row: int = 0) -> jax.Array:
    """[B] typed PRNG keys: row i ↦ fold_in(key(seed), first_row + i); seed in [0, 2^32)."""
    check_seed(seed)
    base = jax.random.key(seed)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(first_row, first_row + batch))


@dataclasses.dataclass(frozen=True, eq=False)
class Sampler:
    """Jitted sampling for one model config; holds no mutable state (see the module docstring).

    Hashable by its config's *value* (:func:`config_key`): two samplers of equal configs are equal,
    so the jitted methods (``self`` is a static argument, as in gemma's ``SamplerLoop``) and the
    compiled chunk programs are shared between instances instead of living and dying with each.
    Do not mutate ``cfg`` after construction (a mutated config simply keys other programs).
    """

    cfg: ModelConfig

    def __hash__(self) -> int:
        return hash(config_key(self.cfg))

    def __eq__(self, other) -> bool:
        return isinstance(other, Sampler) and config_key(self.cfg) == config_key(other.cfg)

    @functools.cached_property
    def decoder(self) -> CachedDecoder:
        return CachedDecoder(self.cfg)

    # --- jitted pieces --------------------------------------------------------------------
    @functools.partial(jax.jit, static_argnames=("self", "spec"))
    def _begin(self, params, points, prompt, grammar, spec: CacheSpec) -> LoopState:
        cache = self.decoder.start(params, points, spec)
        logits, cache = self.decoder.prefill(params, cache, prompt, spec)
        done = jnp.zeros((spec.batch,), bool)
        return LoopState(cache, logits, grammar, done, jnp.zeros((), jnp.int32), done)

    def _step(
        self, params, state: LoopState, keys, sp: SamplingParams, spec, phase, uv, use_filters, use_grammar
    ):
        remaining = sp.max_tokens - state.generated
        finished = state.done | (remaining <= 0)
        bound = state.budget_bound
        if use_grammar:
            allowed = grammar_lib.allowed_tokens(state.grammar, remaining, self.cfg.vocab_size, uv=uv)
            bound = bound | (~finished & grammar_lib.budget_binds(state.grammar, remaining, uv=uv))
        else:
            ids = jnp.arange(self.cfg.vocab_size)
            real = (ids < vocab.VOCAB_SIZE) & (ids != vocab.BOS) & (ids != vocab.PAD)
            allowed = jnp.broadcast_to(real, state.logits.shape)
        position = state.cache["position"]
        step_keys = jax.vmap(jax.random.fold_in, (0, None))(keys, position)
        token = sample_tokens(state.logits, allowed, step_keys, sp, use_filters)
        token = jnp.where(finished, vocab.PAD, token)
        done = finished | (token == vocab.EOS)
        logits, cache = self.decoder.decode_step(params, state.cache, token, spec, phase)
        grammar = grammar_lib.advance(state.grammar, token)
        new = LoopState(cache, logits, grammar, done, state.generated + 1, bound)
        return new, token

    @functools.partial(
        jax.jit,
        static_argnames=("self", "spec", "phases", "repeats", "uv", "use_filters", "use_grammar"),
        donate_argnames=("state",),
    )
    def _run(
        self, params, state: LoopState, keys, sp, *, spec, phases, repeats, uv, use_filters, use_grammar
    ):
        """``repeats`` × (one step per static phase in ``phases``) → (state, tokens [B, n])."""

        def superstep(st, _):
            tokens = []
            for phase in phases:
                st, tok = self._step(params, st, keys, sp, spec, phase, uv, use_filters, use_grammar)
                tokens.append(tok)
            return st, jnp.stack(tokens, axis=1)

        if repeats == 1:
            return superstep(state, None)
        state, tokens = jax.lax.scan(superstep, state, None, length=repeats)
        return state, jnp.moveaxis(tokens, 0, 1).reshape(spec.batch, -1)

    # --- public API -------------------------------------------------------------------------
    def generate(
        self,
        params: Any,
        points,
        *,
        prompt=None,
        temperature=DEFAULT_TEMPERATURE,
        top_k=0,
        top_p=1.0,
        max_tokens=1024,
        seed: int = 0,
        first_row: int = 0,
        uv: bool = False,
        sliding_window="model",
        chunk_tokens: int = 256,
        use_grammar: bool = True,
        stop_when_done: bool = True,
        progress: bool = False,
        compiler_options: dict | None = None,
        on_chunk: Callable[[int, int, float], bool] | None = None,
    ) -> Generation:
        """Sample token sequences conditioned on ``points``.

        points [B, P, 6] float32 (xyz, normal; the token frame); prompt [B, L0] or [L0] ints starting
        with BOS (default: BOS only; the rest must satisfy the grammar); temperature / top_k / top_p /
        max_tokens: scalars or per-row [B]; max_tokens counts the tokens after the prompt, EOS
        included (the grammar makes every row end with EOS within it, winding it up only in its
        last few tokens; ``Generation.hit_budget`` flags such rows); seed / first_row: the rows'
        random streams (see the module docstring); uv: allow UV-island markers (C1uv) — the first
        strip then opens an island; sliding_window: see :func:`make_cache_spec` (default: each
        depth's training window); chunk_tokens: tokens per jitted chunk (:func:`chunk_length`: at
        most the budget rounded up to ``CHUNK_BUCKET``, then to a multiple of prod(k));
        use_grammar=False is the paper's discard-only decoding: every real id except BOS and PAD
        may be sampled, each sampled token is fed back, the row stops at EOS or its budget
        (no EOS then) and the detokenizer discards the invalid tokens; stop_when_done=False runs
        all ``max_tokens`` steps (benchmarks); compiler_options: XLA options for the loop's
        compilation (e.g. ``{"xla_backend_optimization_level": 0}`` compiles faster for short runs);
        on_chunk(steps, budget, seconds) is called after each chunk (steps: decode steps run so far,
        seconds: decode time so far) and ends the loop when it returns False: the rows keep the
        tokens made so far (those without EOS are flagged in ``hit_budget``, as when the budget
        ends them) — a progress display and a stop button (``sato_jax.demo``).
        """
        points = jnp.asarray(points, jnp.float32)
        if points.ndim != 3 or points.shape[-1] != 6:
            raise ValueError(f"points must be [B, P, 6] (xyz, normal), got shape {tuple(points.shape)}")
        params = serving_params(params, self.cfg)  # unrolled, matrices in the compute dtype: once, here
        batch = points.shape[0]
        prompt = self._check_prompt(prompt, batch)
        sp = sampling_params(batch, temperature=temperature, top_k=top_k, top_p=top_p, max_tokens=max_tokens)
        budget = int(np.max(np.asarray(sp.max_tokens)))
        bad, gstate = grammar_lib.check_prefix(prompt[:, 1:], uv=uv)
        if use_grammar:
            if bad >= 0:
                raise ValueError(f"prompt token at index {bad + 1} is not allowed by the token grammar")
            need = np.asarray(grammar_lib.tokens_to_eos(gstate))
            if (np.asarray(sp.max_tokens) < need).any():
                what = "is too small" if prompt.shape[1] == 1 else "cannot complete the prompt"
                raise ValueError(
                    f"max_tokens={max_tokens} {what}: at least {int(need.max())} tokens "
                    f"are needed to reach EOS (the shortest mesh, one triangle, takes "
                    f"{grammar_lib.MIN_TOKENS_TO_EOS} after BOS)"
                )
        prompt_len = prompt.shape[1]
        spec = make_cache_spec(self.cfg, batch, prompt_len + budget, sliding_window)
        superstep = spec.superstep
        chunk = chunk_length(chunk_tokens, budget, superstep)
        keys = row_keys(seed, batch, first_row)
        use_filters = bool((np.asarray(sp.top_k) > 0).any() or (np.asarray(sp.top_p) < 1).any())
        static = dict(spec=spec, uv=bool(uv), use_filters=use_filters, use_grammar=bool(use_grammar))
        options = dict(compiler_options or {})

        t0 = time.perf_counter()
        state = self._begin(params, points, jnp.asarray(prompt), gstate, spec=spec)
        head = tuple(range(prompt_len % superstep, superstep)) if prompt_len % superstep else ()
        body = tuple(range(superstep))
        run_head = (
            self._compiled(params, state, keys, sp, options, phases=head, repeats=1, **static)
            if head
            else None
        )
        run_body = self._compiled(
            params, state, keys, sp, options, phases=body, repeats=chunk // superstep, **static
        )
        jax.block_until_ready(state)
        compile_seconds = time.perf_counter() - t0

        pieces = [np.asarray(prompt)]
        chunk_times = []
        steps = 0
        bar = tqdm.tqdm(total=budget, unit="tok", disable=not progress, desc="generating", leave=False)
        t0 = time.perf_counter()
        for run in ([run_head] if run_head else []) + [run_body] * (-(-budget // chunk) + 1):
            if steps >= budget or (stop_when_done and steps and bool(np.asarray(state.done).all())):
                break
            tick = time.perf_counter()
            state, tokens = run(params, state, keys, sp)
            tokens = np.asarray(tokens)
            chunk_times.append((tokens.shape[1], time.perf_counter() - tick))
            pieces.append(tokens)
            steps += tokens.shape[1]
            bar.update(min(tokens.shape[1], budget - bar.n))
            bar.set_postfix(done=f"{int(np.asarray(state.done).sum())}/{batch}")
            if on_chunk is not None and not on_chunk(min(steps, budget), budget, time.perf_counter() - t0):
                break
        seconds = time.perf_counter() - t0
        bar.close()
        out = np.concatenate(pieces, axis=1)[:, : prompt_len + budget]
        is_eos = out[:, prompt_len:] == vocab.EOS
        ended = is_eos.any(axis=1)
        first_eos = np.where(ended, is_eos.argmax(axis=1), out.shape[1] - prompt_len - 1)
        lengths = prompt_len + first_eos + 1
        valid = np.arange(out.shape[1])[None] < lengths[:, None]
        out = np.where(valid, out, vocab.PAD).astype(np.int32)
        hit_budget = ~ended | np.asarray(state.budget_bound)
        return Generation(
            out,
            lengths,
            ended,
            steps,
            seconds,
            compile_seconds,
            prompt_len,
            tuple(chunk_times),
            hit_budget,
            np.asarray(sp.max_tokens),
        )

    def _compiled(self, params, state, keys, sp, options, **static):
        """AOT-compile one run (so timings exclude compilation), shared by equal samplers."""
        leaves, treedef = jax.tree.flatten((params, state, keys, sp))
        abstract = tuple(
            jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding, weak_type=jax.typeof(x).weak_type)
            for x in leaves
        )
        return _compile_run(
            self, treedef, abstract, tuple(sorted(static.items())), tuple(sorted(options.items()))
        )

    @staticmethod
    def _check_prompt(prompt, batch: int) -> np.ndarray:
        if prompt is None:
            return np.full((batch, 1), vocab.BOS, np.int32)
        arr = np.asarray(prompt)
        if arr.dtype.kind not in "iu":
            raise ValueError(f"prompt must hold integer token ids, got dtype {arr.dtype}")
        if arr.ndim == 1:
            arr = np.broadcast_to(arr, (batch, arr.shape[0]))
        if arr.ndim != 2 or arr.shape[0] != batch or arr.shape[1] < 1:
            raise ValueError(f"prompt must be [L0] or [{batch}, L0] with L0 >= 1, got shape {arr.shape}")
        if (arr[:, 0] != vocab.BOS).any():
            raise ValueError(f"prompt must start with BOS ({vocab.BOS})")
        if ((arr < 0) | (arr >= vocab.VOCAB_SIZE)).any():
            raise ValueError(f"prompt ids must lie in [0, {vocab.VOCAB_SIZE})")
        return arr.astype(np.int32)


@functools.lru_cache(maxsize=64)
def _compile_run(sampler: Sampler, treedef, abstract: tuple, static: tuple, options: tuple):
    """The executable of ``sampler._run`` for one signature (abstract leaves, static args, XLA
    options). JAX does not cache AOT compiles; this memo plays the part of jit's own cache, keyed
    on hashable values (the sampler's config value, shapes, dtypes, shardings)."""
    params, state, keys, sp = jax.tree.unflatten(treedef, abstract)
    lowered = Sampler._run.lower(sampler, params, state, keys, sp, **dict(static))  # self is static
    return lowered.compile(dict(options) or None)
