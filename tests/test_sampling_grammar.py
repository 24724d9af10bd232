"""The token grammar: accepts every encoder sequence, and masks sampling into clean decodes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sato_jax.data.procedural import FAMILIES, generate
from sato_jax.mesh import normalize_vertices
from sato_jax.sampling import grammar
from sato_jax.sampling.sampler import sample_tokens, sampling_params
from sato_jax.tokenizer import decode, encode, vocab

V = vocab.PADDED_VOCAB_SIZE
BIG = jnp.asarray([10**6], jnp.int32)
# The random-logits scans run ~12x faster optimised than at the suite's -O0 (XLA_FLAGS in
# conftest.py) and compile no slower: their cost is run time (the top-k / top-p bisections).
OPTIMISED = {"xla_backend_optimization_level": 2}


def state_after(tokens, uv=False):
    bad, state = grammar.check_prefix(np.asarray(tokens, np.int32), uv=uv)
    assert bad == -1
    return state


def allowed_ids(state, uv=False, remaining=BIG):
    return np.flatnonzero(np.asarray(grammar.allowed_tokens(state, remaining, V, uv=uv))[0])


def c1t(code):
    return vocab.C1T_OFFSET + code


def c2(code):
    return vocab.C2_OFFSET + code


def c3(code):
    return vocab.C3_OFFSET + code


def test_every_encoder_sequence_of_the_procedural_families_is_accepted():
    rows = []
    for family in FAMILIES:
        mesh = generate(family, 0)
        vertices = normalize_vertices(mesh.vertices)
        for mode in ("tri", "quad"):
            for uv in (False, True):
                island = mesh.face_island if uv else None
                rows.append((encode(vertices, mesh.faces, mode=mode, face_island=island), uv))
    for uv in (False, True):
        seqs = [t for t, u in rows if u == uv]
        width = max(len(t) for t in seqs) - 1
        batch = np.full((len(seqs), width), vocab.PAD, np.int32)  # PAD after EOS is allowed
        for i, t in enumerate(seqs):
            batch[i, : len(t) - 1] = t[1:]
        bad, state = grammar.check_prefix(batch, uv=uv)
        assert bad == -1, f"uv={uv}: grammar rejects an encoder token at index {bad + 1}"
        assert (np.asarray(state.phase) == grammar.PHASE_DONE).all()


def test_first_token_opens_a_strip_or_in_uv_mode_an_island():
    start = grammar.initial_state(1)
    assert set(allowed_ids(start)) == set(range(vocab.C1T_OFFSET, vocab.C1UV_OFFSET))
    assert set(allowed_ids(start, uv=True)) == set(range(vocab.C1UV_OFFSET, vocab.C2_OFFSET))


def test_c2_follows_c1_and_c3_follows_c2():
    assert set(allowed_ids(state_after([c1t(5)]))) == set(range(vocab.C2_OFFSET, vocab.C3_OFFSET))
    assert set(allowed_ids(state_after([c1t(5), c2(7)]))) == set(range(vocab.C3_OFFSET, vocab.BOS))


def test_after_one_vertex_prefix_sharing_is_canonical_and_no_eos_or_new_strip():
    ids = set(allowed_ids(state_after([c1t(5), c2(7), c3(9)])))
    assert vocab.EOS not in ids and not ids & set(range(vocab.C1T_OFFSET, vocab.C2_OFFSET))
    assert vocab.C1GEO_OFFSET + 5 not in ids and vocab.C1GEO_OFFSET + 4 in ids  # same c1 → no C1geo
    assert c2(7) not in ids and c2(6) in ids  # same c2 → bare C3 instead
    assert c3(9) not in ids and c3(8) in ids  # the same vertex again would be degenerate
    assert not ids & {vocab.BOS, vocab.PAD} and max(ids) < vocab.VOCAB_SIZE


def test_eos_and_new_strips_only_after_a_strip_with_a_face():
    two = [c1t(5), c2(7), c3(9), c3(10)]
    assert vocab.EOS not in allowed_ids(state_after(two))
    ids = set(allowed_ids(state_after(two + [c3(11)])))
    assert vocab.EOS in ids and c1t(0) in ids
    assert not ids & set(range(vocab.C1UV_OFFSET, vocab.C2_OFFSET))  # no C1uv outside UV mode
    # Distance 2 (shares the new face) is banned; at odd index the quad's 4th corner (distance 3).
    assert c3(9) not in ids and c3(10) not in ids and c3(11) not in ids
    four = set(allowed_ids(state_after(two + [c3(11), c3(12)])))
    assert c3(9) in four and c3(10) in four and c3(11) not in four and c3(12) not in four


def test_budget_forces_eos_and_only_pad_after_it():
    seq = [c1t(5), c2(7), c3(9), c3(10), c3(11)]
    state = state_after(seq)
    assert list(allowed_ids(state, remaining=jnp.asarray([1]))) == [vocab.EOS]
    assert grammar.tokens_to_eos(state_after(seq[:1])).tolist() == [5]
    assert list(allowed_ids(state_after(seq + [vocab.EOS]))) == [vocab.PAD]
    bad, _ = grammar.check_prefix(np.asarray(seq + [c2(3), vocab.EOS]), uv=False)
    assert bad == 6  # EOS in the middle of a vertex


@pytest.mark.parametrize("uv", [False, True])
def test_random_logits_sampled_under_the_grammar_decode_with_nothing_discarded(uv):
    """100 rows per mode (200 in all) with random sampling parameters and random (peaked) logits."""
    batch, steps = 100, 60
    rng = np.random.default_rng(int(uv))
    params = sampling_params(
        batch,
        temperature=rng.uniform(0.0, 2.0, batch),
        top_k=rng.choice([0, 1, 5, 50], batch),
        top_p=rng.uniform(0.05, 1.0, batch),
        max_tokens=rng.integers(grammar.MIN_TOKENS_TO_EOS, steps + 1, batch),
    )

    table = jnp.asarray(4.0 * rng.normal(size=(61, V)), jnp.float32)  # logits rows, drawn cheaply

    def run(key):
        def step(carry, t):
            state, done, key = carry
            key, k_rows = jax.random.split(key)
            logits = table[(jnp.arange(batch) * 7 + t * 13) % table.shape[0]]
            allowed = grammar.allowed_tokens(state, params.max_tokens - t, V, uv=uv)
            tok = sample_tokens(logits, allowed, jax.random.split(k_rows, batch), params, True)
            tok = jnp.where(done, vocab.PAD, tok)
            return (grammar.advance(state, tok), done | (tok == vocab.EOS), key), tok

        init = (grammar.initial_state(batch), jnp.zeros(batch, bool), key)
        return jax.lax.scan(step, init, jnp.arange(steps))[1].T

    key = jax.random.key(7)
    tokens = np.asarray(jax.jit(run).lower(key).compile(OPTIMISED)(key))
    max_tokens = np.asarray(params.max_tokens)
    for row, budget in zip(tokens, max_tokens):
        eos = np.flatnonzero(row == vocab.EOS)
        assert len(eos) and eos[0] < budget  # ended with EOS within its budget
        seq = np.concatenate([[vocab.BOS], row])
        for mode in ("tri", "quad"):
            mesh = decode(seq, mode=mode)
            assert mesh.tokens_discarded == 0 and mesh.strips_dropped == 0
            assert mesh.faces_dropped_degenerate == 0 and len(mesh.faces) >= 1
    has_island_marker = ((tokens >= vocab.C1UV_OFFSET) & (tokens < vocab.C2_OFFSET)).any()
    assert has_island_marker == uv
