"""Token grammar of SATO sequences (SPEC §2.4/§2.5) as a vectorized JAX state machine.

Sampling masks every token that would make the sequence decode with a discarded token, a dropped
strip, a degenerate face or no EOS within the row's budget. Rules (per row, after BOS):

* the first token is ``C1t`` (``C1uv`` in UV mode); ``C1uv`` only ever appears in UV mode;
* after a C1* token comes a C2; after a C2 comes a C3 (which completes the vertex);
* at a vertex boundary of a strip: ``C1geo`` (a c1 different from the previous vertex's), ``C2``
  (a c2 different from the previous vertex's) or a bare ``C3`` — the encoder's prefix sharing;
* a new strip (``C1t``/``C1uv``) and ``EOS`` only after the current strip has >= 3 vertices
  (a strip gives a face), so EOS only after a complete vertex;
* a C3 may not recreate one of the strip's previous vertices that shares a face with the new one
  (distance 1 and 2; distance 3 at odd strip index, the other corner of a quad) — such faces
  would be degenerate in tri or quad decoding;
* budget: with ``R`` tokens left (this one included), a token is allowed only if the sequence can
  still end with EOS within ``R`` tokens, so every row ends with EOS by its ``max_tokens``;
* after EOS only PAD; BOS, PAD (before EOS) and padded vocabulary ids are never allowed.

All the encoder's sequences are accepted (tested on procedural and real meshes).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sato_jax.tokenizer import vocab

# Token classes.
C1GEO, C1T, C1UV, C2, C3, BOS, EOS, PAD, INVALID = range(9)
NUM_CLASSES = 9
PHASE_BOUNDARY, PHASE_NEED_C2, PHASE_NEED_C3, PHASE_DONE = 0, 1, 2, 3
HISTORY = 3  # previous strip vertices a new vertex may share a face with (quad corners)
MIN_STRIP = 3  # vertices a strip needs to give a face
# Tokens from the start state to EOS at the least: C1t C2 C3, two bare C3s, EOS.
MIN_TOKENS_TO_EOS = 6


def token_classes(vocab_size: int) -> np.ndarray:
    """(vocab_size,) int32 class of every id (ids ≥ VOCAB_SIZE are INVALID)."""
    ids = np.arange(vocab_size)
    cls = np.full(vocab_size, INVALID, np.int32)
    cls[ids < vocab.C1T_OFFSET] = C1GEO
    cls[(ids >= vocab.C1T_OFFSET) & (ids < vocab.C1UV_OFFSET)] = C1T
    cls[(ids >= vocab.C1UV_OFFSET) & (ids < vocab.C2_OFFSET)] = C1UV
    cls[(ids >= vocab.C2_OFFSET) & (ids < vocab.C3_OFFSET)] = C2
    cls[(ids >= vocab.C3_OFFSET) & (ids < vocab.NUM_LEVEL_TOKENS)] = C3
    cls[ids == vocab.BOS] = BOS
    cls[ids == vocab.EOS] = EOS
    cls[ids == vocab.PAD] = PAD
    return cls


def _class_offsets() -> np.ndarray:
    """(NUM_CLASSES,) id offset of each class (code = id − offset)."""
    off = np.zeros(NUM_CLASSES, np.int32)
    off[[C1GEO, C1T, C1UV, C2, C3]] = [
        vocab.C1GEO_OFFSET,
        vocab.C1T_OFFSET,
        vocab.C1UV_OFFSET,
        vocab.C2_OFFSET,
        vocab.C3_OFFSET,
    ]
    return off


class GrammarState(NamedTuple):
    """Per-row state, all int32.

    phase [B]: 0 vertex boundary, 1 needs C2, 2 needs C3, 3 done (EOS emitted).
    c1, c2 [B]: codes of the current vertex prefix (= the previous vertex's at a boundary).
    strip_len [B]: completed vertices of the current strip (0 at the start and after a marker).
    history [B, 3, 3]: (c1, c2, c3) of the strip's last 3 vertices, most recent first, −1 = none.
    """

    phase: jax.Array
    c1: jax.Array
    c2: jax.Array
    strip_len: jax.Array
    history: jax.Array


def initial_state(batch: int) -> GrammarState:
    """The state right after BOS for ``batch`` rows."""
    zeros = jnp.zeros((batch,), jnp.int32)
    return GrammarState(zeros, zeros - 1, zeros - 1, zeros, jnp.full((batch, HISTORY, 3), -1, jnp.int32))


def _tokens_to_eos_after_vertex(completed: jax.Array) -> jax.Array:
    """Least tokens to EOS at a boundary with ``completed`` strip vertices: bare C3s, then EOS."""
    return jnp.maximum(MIN_STRIP - completed, 0) + 1


def _allowed_classes(state: GrammarState, remaining: jax.Array, uv: bool) -> jax.Array:
    """[B, NUM_CLASSES] bool: the token classes each row may emit next with ``remaining`` tokens."""
    phase, sl = state.phase, state.strip_len
    left = remaining - 1  # tokens left after this one
    boundary = phase == PHASE_BOUNDARY
    start = boundary & (sl == 0)
    cont = boundary & (sl > 0)
    after_vertex = _tokens_to_eos_after_vertex(sl + 1)  # once the vertex in progress completes
    new_strip = (start | (cont & (sl >= MIN_STRIP))) & (2 + _tokens_to_eos_after_vertex(1) <= left)
    return jnp.stack(
        [
            cont & (2 + after_vertex <= left),  # C1geo
            new_strip & ~(start & uv),  # C1t (UV mode starts with an island)
            new_strip & uv,  # C1uv
            (cont | (phase == PHASE_NEED_C2)) & (1 + after_vertex <= left),  # C2
            (cont | (phase == PHASE_NEED_C3)) & (after_vertex <= left),  # C3
            jnp.zeros_like(cont),  # BOS
            cont & (sl >= MIN_STRIP) & (remaining >= 1),  # EOS
            phase == PHASE_DONE,  # PAD
            jnp.zeros_like(cont),  # padded ids
        ],
        axis=1,
    )


def budget_binds(state: GrammarState, remaining: jax.Array, *, uv: bool) -> jax.Array:
    """[B] bool: the budget (``remaining`` tokens, this one included) removes a token class the
    grammar would otherwise allow — the row is being wound up to end with EOS in time."""
    unlimited = jnp.full_like(remaining, jnp.iinfo(jnp.int32).max // 2)
    free = _allowed_classes(state, unlimited, uv)
    return (free & ~_allowed_classes(state, remaining, uv)).any(axis=1)


def allowed_tokens(state: GrammarState, remaining: jax.Array, vocab_size: int, *, uv: bool) -> jax.Array:
    """[B, vocab_size] bool: the tokens each row may emit next.

    remaining [B] int32: tokens the row may still emit, this one included (its budget).
    A row with ``need(state) <= remaining`` always has at least one allowed token.
    """
    cls = jnp.asarray(token_classes(vocab_size))  # [V]
    ids = jnp.arange(vocab_size, dtype=jnp.int32)
    code = ids - jnp.asarray(_class_offsets())[cls]  # [V]
    sl = state.strip_len
    cont = (state.phase == PHASE_BOUNDARY) & (sl > 0)
    per_class = _allowed_classes(state, remaining, uv)  # [B, NUM_CLASSES]
    ok = per_class[:, cls]  # [B, V]
    # Prefix sharing is canonical: a C1geo / boundary C2 must change the code it re-emits.
    ok &= ~((cls == C1GEO)[None] & (code[None] == state.c1[:, None]))
    ok &= ~((cls == C2)[None] & cont[:, None] & (code[None] == state.c2[:, None]))
    # No C3 recreating a strip vertex that would share a face with the new one.
    hist = state.history  # [B, 3, 3]
    same_prefix = (hist[:, :, 0] == state.c1[:, None]) & (hist[:, :, 1] == state.c2[:, None])
    odd_index = (sl % 2 == 1)[:, None]
    in_face = jnp.concatenate([jnp.ones_like(same_prefix[:, :2]), odd_index], axis=1)
    banned_c3 = jnp.where(same_prefix & in_face, hist[:, :, 2], -1)  # [B, 3]
    hits = (code[None, None, :] == banned_c3[:, :, None]).any(axis=1)  # [B, V]
    ok &= ~((cls == C3)[None] & hits)
    return ok


def advance(state: GrammarState, tokens: jax.Array) -> GrammarState:
    """The state after each row emits ``tokens`` [B] int32 (assumed allowed)."""
    vocab_size = max(vocab.VOCAB_SIZE, 1)
    cls = jnp.asarray(token_classes(vocab_size))[jnp.clip(tokens, 0, vocab_size - 1)]
    cls = jnp.where((tokens < 0) | (tokens >= vocab_size), INVALID, cls)
    code = tokens - jnp.asarray(_class_offsets())[cls]
    is_c1 = (cls == C1GEO) | (cls == C1T) | (cls == C1UV)
    new_strip = (cls == C1T) | (cls == C1UV)
    is_c2, is_c3 = cls == C2, cls == C3
    phase = jnp.select(
        [is_c1, is_c2, is_c3, cls == EOS],
        [PHASE_NEED_C2, PHASE_NEED_C3, PHASE_BOUNDARY, PHASE_DONE],
        state.phase,
    )
    c1 = jnp.where(is_c1, code, state.c1)
    c2 = jnp.where(is_c2, code, state.c2)
    vertex = jnp.stack([c1, c2, code], axis=1)[:, None]  # [B, 1, 3]
    pushed = jnp.concatenate([vertex, state.history[:, :-1]], axis=1)
    history = jnp.where(is_c3[:, None, None], pushed, state.history)
    history = jnp.where(new_strip[:, None, None], -1, history)
    strip_len = jnp.where(new_strip, 0, state.strip_len + is_c3.astype(jnp.int32))
    return GrammarState(phase.astype(jnp.int32), c1, c2, strip_len, history)


def tokens_to_eos(state: GrammarState) -> jax.Array:
    """[B] int32: the fewest tokens (EOS included) that complete each row validly (0 once done)."""
    sl = state.strip_len
    boundary = jnp.where(sl == 0, MIN_TOKENS_TO_EOS, _tokens_to_eos_after_vertex(sl))
    return jnp.select(
        [state.phase == PHASE_BOUNDARY, state.phase == PHASE_NEED_C2, state.phase == PHASE_NEED_C3],
        [boundary, 2 + _tokens_to_eos_after_vertex(sl + 1), 1 + _tokens_to_eos_after_vertex(sl + 1)],
        0,
    ).astype(jnp.int32)


def _scan_accept(tokens: jax.Array, uv: bool) -> tuple[jax.Array, GrammarState]:
    """tokens [B, T] (after BOS) → (first rejected index [B] (−1 = all accepted), final state)."""
    batch = tokens.shape[0]
    big = jnp.full((batch,), jnp.iinfo(jnp.int32).max // 2, jnp.int32)

    def step(carry, xs):
        state, bad = carry
        t, tok = xs
        ok = allowed_tokens(state, big, vocab.VOCAB_SIZE, uv=uv)
        in_range = (tok >= 0) & (tok < vocab.VOCAB_SIZE)
        tok_ok = in_range & jnp.take_along_axis(ok, jnp.clip(tok, 0, vocab.VOCAB_SIZE - 1)[:, None], 1)[:, 0]
        bad = jnp.where((bad < 0) & ~tok_ok, t, bad)
        return (advance(state, tok), bad), None

    init = (initial_state(batch), jnp.full((batch,), -1, jnp.int32))
    steps = jnp.arange(tokens.shape[1], dtype=jnp.int32)
    (state, bad), _ = jax.lax.scan(step, init, (steps, tokens.T))
    return bad, state


_scan_accept_jit = jax.jit(_scan_accept, static_argnames=("uv",))


def check_prefix(tokens, *, uv: bool) -> tuple[int, GrammarState]:
    """Run the grammar over one or more token rows after BOS.

    tokens: [T] or [B, T] integer ids (not including the leading BOS). Returns (index of the
    first token the grammar rejects in any row, or −1; the final state, batched [B, ...]).
    """
    arr = np.asarray(tokens)
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.dtype.kind not in "iu":
        raise ValueError(f"tokens must be a [T] or [B, T] integer array, got {arr.dtype} {arr.shape}")
    if arr.shape[1] == 0:
        return -1, initial_state(arr.shape[0])
    bad, state = _scan_accept_jit(jnp.asarray(arr, jnp.int32), uv)
    bad = np.asarray(bad)
    rejected = bad[bad >= 0]
    return (int(rejected.min()) if len(rejected) else -1), state
