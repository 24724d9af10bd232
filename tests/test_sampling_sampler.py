"""The jitted sampler: clean decodes, determinism, batch independence, greedy == full-forward argmax."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tiny_model import TINY_MODEL

import sato_jax.model as model_lib
from sato_jax.config import load_config
from sato_jax.data.procedural import generate as procedural_mesh
from sato_jax.mesh import normalize_vertices
from sato_jax.model import layer_stacking
from sato_jax.sampling import grammar
from sato_jax.sampling.sampler import Sampler, categorical_by_cdf, filter_logits, row_keys
from sato_jax.tokenizer import decode, encode, vocab

FAST = {"xla_backend_optimization_level": 0}  # tests: compile time dominates
# ... except for the 200-row batch: its decode runs ~9x faster optimised and compiles no slower.
OPTIMISED = {"xla_backend_optimization_level": 2}
TINY = TINY_MODEL
BUDGET = 40
# The multi-row tests share one program signature (6 rows, top-p on, 12-token chunks), the batch-1
# tests another (top-p on, 9-token chunks): each chunk program compiles once per process (the
# sampler's memo) and once per run (the persistent cache), instead of once per test.
ROWS = 6
SHARED = dict(max_tokens=BUDGET, top_p=0.95, chunk_tokens=12, compiler_options=FAST)
SINGLE = dict(max_tokens=BUDGET, top_p=0.95, chunk_tokens=9, compiler_options=FAST)


@pytest.fixture(scope="module")
def model(tiny_model):
    cfg, params = tiny_model
    return cfg, params, Sampler(cfg)


def random_points(batch, seed=0):
    return np.random.default_rng(seed).normal(size=(batch, 16, 6)).astype(np.float32) * 0.3


def assert_clean(row):
    for mode in ("tri", "quad"):
        mesh = decode(row, mode=mode)
        assert mesh.tokens_discarded == 0 and mesh.strips_dropped == 0
        assert mesh.faces_dropped_degenerate == 0 and len(mesh.faces) >= 1


def test_200_random_parameter_samples_decode_with_zero_discarded_tokens(model):
    cfg, params, sampler = model
    batch = 200
    rng = np.random.default_rng(1)
    max_tokens = rng.integers(grammar.MIN_TOKENS_TO_EOS, BUDGET + 1, batch)
    out = sampler.generate(
        params,
        random_points(batch, 1),
        temperature=rng.uniform(0.0, 1.5, batch),
        top_k=rng.choice([0, 1, 10, 100], batch),
        top_p=rng.uniform(0.1, 1.0, batch),
        max_tokens=max_tokens,
        seed=5,
        uv=True,
        chunk_tokens=12,
        compiler_options=OPTIMISED,
    )
    assert out.ended.all() and (out.lengths <= 1 + max_tokens).all()
    for row, length in zip(out.tokens, out.lengths):
        assert row[0] == vocab.BOS and row[length - 1] == vocab.EOS and (row[length:] == vocab.PAD).all()
        assert_clean(row)


def test_same_seed_gives_the_same_output_and_another_seed_differs(model):
    cfg, params, sampler = model
    points = random_points(ROWS, 2)
    a = sampler.generate(params, points, seed=3, **SHARED)
    b = sampler.generate(params, points, seed=3, **SHARED)
    c = sampler.generate(params, points, seed=4, **SHARED)
    np.testing.assert_array_equal(a.tokens, b.tokens)
    assert (a.tokens != c.tokens).any()
    for row in a.tokens:
        assert_clean(row)


def test_each_batch_row_equals_that_row_sampled_alone_with_another_chunk_size(model):
    cfg, params, sampler = model
    points = random_points(ROWS, 3)
    batch = sampler.generate(params, points, seed=11, **SHARED)
    for row in (0, ROWS - 1):
        alone = sampler.generate(params, points[row : row + 1], first_row=row, seed=11, **SINGLE)
        np.testing.assert_array_equal(alone.tokens[0], batch.tokens[row])


def test_on_chunk_reports_progress_and_a_false_return_stops_keeping_the_tokens_made(model):
    cfg, params, sampler = model
    points = random_points(ROWS, 4)
    kw = dict(SHARED, seed=7, stop_when_done=False)
    full = sampler.generate(params, points, **kw)
    calls = []
    stopped = sampler.generate(params, points, on_chunk=lambda *a: calls.append(a) or len(calls) < 2, **kw)
    (first, budget, t1), (made, _, t2) = calls  # the first run may be the short alignment head
    assert budget == BUDGET and made == first + 12 and t2 >= t1 > 0  # decode seconds so far
    assert stopped.steps == made < full.steps
    np.testing.assert_array_equal(stopped.tokens[:, : 1 + made], full.tokens[:, : 1 + made])
    cut = ~stopped.ended
    assert (stopped.lengths[cut] == 1 + made).all() and stopped.hit_budget[cut].all()


def test_a_chunk_never_runs_far_past_the_budget(model):
    # One chunk is a fixed-length scan whose every step runs: --chunk-tokens 20000 for a 50-token
    # budget ran 20,000 steps (70x the time); now at most the budget rounded up to the bucket.
    from sato_jax.sampling.sampler import CHUNK_BUCKET, chunk_length

    cfg, params, sampler = model
    points = random_points(1, 4)
    huge = sampler.generate(params, points, **dict(SINGLE, chunk_tokens=20_000))
    ran = [tokens for tokens, _ in huge.chunk_times]  # tokens each jitted run made (head, then chunks)
    assert max(ran) == chunk_length(20_000, BUDGET, int(np.prod(cfg.shortening))) < 300, ran  # not 20,000
    np.testing.assert_array_equal(huge.tokens, sampler.generate(params, points, **SINGLE).tokens)

    assert chunk_length(20_000, 50, 9) == 261 and chunk_length(20_000, 50, 1) == CHUNK_BUCKET
    assert chunk_length(20_000, 600, 1) == 3 * CHUNK_BUCKET  # a 600-token budget: 768
    assert chunk_length(12, 40, 9) == 18 and chunk_length(8, 60, 1) == 8  # the tests' chunks: unchanged
    assert chunk_length(256, 10_000, 9) == 261  # the default chunk, a long budget: unchanged


def test_greedy_tokens_are_the_full_forward_argmax_over_the_grammar_mask(model):
    cfg, params, sampler = model
    points = random_points(1, 4)
    out = sampler.generate(params, points, temperature=0.0, **SINGLE)  # greedy: top_p plays no part
    seq = out.tokens[:, : out.lengths[0]]
    apply = jax.jit(model_lib.build(cfg).apply).lower(params, jnp.asarray(seq), jnp.asarray(points))
    logits = apply.compile(FAST)(params, jnp.asarray(seq), jnp.asarray(points))[0]
    state = grammar.initial_state(1)
    for t in range(1, seq.shape[1]):
        remaining = jnp.asarray([BUDGET - (t - 1)], jnp.int32)
        allowed = grammar.allowed_tokens(state, remaining, cfg.vocab_size, uv=False)[0]
        expected = int(jnp.argmax(jnp.where(allowed, logits[t - 1], -jnp.inf)))
        assert seq[0, t] == expected, f"position {t}"
        state = grammar.advance(state, jnp.asarray(seq[:, t], jnp.int32))


def test_hit_budget_flags_exactly_the_rows_the_budget_wound_up(model):
    cfg, params, sampler = model
    max_tokens = np.array([6, 9, 14, 20, 30, BUDGET])
    assert len(max_tokens) == ROWS
    out = sampler.generate(
        params, random_points(ROWS, 6), temperature=1.0, seed=2, **dict(SHARED, max_tokens=max_tokens)
    )
    assert out.ended.all() and out.hit_budget.dtype == bool
    np.testing.assert_array_equal(out.max_tokens, max_tokens)
    assert out.hit_budget[0]  # 6 tokens: the one-triangle mesh, every token forced
    for row, length, budget, hit in zip(out.tokens, out.lengths, max_tokens, out.hit_budget):
        state, expected = grammar.initial_state(1), False
        for t in range(1, length):  # replay: did the budget remove a choice at any token?
            remaining = jnp.asarray([budget - (t - 1)], jnp.int32)
            expected |= bool(grammar.budget_binds(state, remaining, uv=False)[0])
            state = grammar.advance(state, jnp.asarray(row[t : t + 1], jnp.int32))
        assert hit == expected


def test_no_grammar_is_discard_only_decoding_stopping_at_eos_or_the_budget(model):
    cfg, params, sampler = model
    out = sampler.generate(
        params,
        random_points(ROWS, 7),
        temperature=1.0,
        max_tokens=BUDGET,
        use_grammar=False,
        seed=4,
        chunk_tokens=12,
        compiler_options=FAST,
    )
    np.testing.assert_array_equal(out.hit_budget, ~out.ended)  # no grammar: only a missing EOS
    assert (out.lengths[~out.ended] == 1 + BUDGET).all()
    discarded = 0
    for row, length, ended in zip(out.tokens, out.lengths, out.ended):
        body = row[1:length]
        assert not np.isin(body, [vocab.BOS, vocab.PAD]).any() and (body < vocab.VOCAB_SIZE).all()
        assert (body[:-1] != vocab.EOS).all() and (body[-1] == vocab.EOS) == ended
        discarded += decode(row[:length], mode="tri").tokens_discarded
    assert discarded > 0  # random parameters: the detokenizer has invalid tokens to discard


def test_greedy_generation_past_three_windows_is_the_per_depth_window_forward_argmax():
    # window 16 → default windows (16, 6); 56 tokens after BOS run through both ring buffers 3.5 times.
    cfg = load_config(None, TINY + ["model.window=16"]).model
    rng = np.random.default_rng(8)
    shapes = model_lib.param_shapes(cfg)
    params = jax.tree.map(lambda s: jnp.asarray(rng.normal(size=s.shape) * 0.3, s.dtype), shapes)
    points = random_points(1, 8)
    budget = 56
    out = Sampler(cfg).generate(
        params,
        points,
        temperature=0.0,
        max_tokens=budget,
        use_grammar=False,
        chunk_tokens=12,
        compiler_options=FAST,
    )
    seq = out.tokens[:, : out.lengths[0]]
    assert seq.shape[1] > 3 * 16  # random parameters: no early EOS at this seed
    fns = model_lib.build(cfg)
    run = jax.jit(lambda p, t, x: fns.apply(p, t, x, sliding_window=(16, 6)))
    logits = run.lower(params, jnp.asarray(seq), jnp.asarray(points)).compile(FAST)(
        params, jnp.asarray(seq), jnp.asarray(points)
    )[0]
    ids = np.arange(cfg.vocab_size)
    allowed = (ids < vocab.VOCAB_SIZE) & (ids != vocab.BOS) & (ids != vocab.PAD)
    expected = np.argmax(np.where(allowed, np.asarray(logits), -np.inf), axis=-1)[:-1]
    np.testing.assert_array_equal(seq[0, 1:], expected)


def test_a_prompt_prefix_is_kept_and_continued(model):
    cfg, params, sampler = model
    mesh = procedural_mesh("rounded_box", 0)
    prefix = encode(normalize_vertices(mesh.vertices), mesh.faces, mode="tri")[:8]  # BOS + 7, mid-vertex
    # max_tokens keeps prompt + budget as in the other batch-1 tests: the same cache and chunk
    # program, no recompile (only the one-step alignment head and the 8-token prefill are new).
    out = sampler.generate(params, random_points(1, 5), prompt=prefix, **dict(SINGLE, max_tokens=BUDGET - 7))
    np.testing.assert_array_equal(out.tokens[0, :8], prefix)
    assert out.ended[0] and out.lengths[0] > 8
    assert_clean(out.tokens[0])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(prompt=[vocab.C1T_OFFSET]), "start with BOS"),
        (dict(prompt=[vocab.BOS, vocab.C2_OFFSET]), "index 1 is not allowed"),
        (dict(prompt=[vocab.BOS, vocab.C1UV_OFFSET]), "not allowed"),  # C1uv without uv
        (dict(max_tokens=5), "at least 6 tokens"),
        (dict(temperature=-1.0), "temperature"),
        (dict(top_p=0.0), "top_p"),
        (dict(top_k=[1, 2]), "top_k"),
        (dict(points=np.zeros((1, 16, 3), np.float32)), "points"),
    ],
)
def test_bad_requests_raise_an_error_naming_the_bad_input(model, kwargs, match):
    cfg, params, sampler = model
    points = kwargs.pop("points", random_points(1))
    with pytest.raises(ValueError, match=match):
        sampler.generate(params, points, **kwargs)


def test_cdf_sampling_matches_the_softmax_and_never_draws_masked_ids():
    probs = np.array([0.5, 0.0, 0.3, 0.2, 0.0])
    logits = jnp.where(jnp.asarray(probs > 0), jnp.log(jnp.asarray(probs) + 1e-30), -jnp.inf)
    draws = np.asarray(
        jax.jit(categorical_by_cdf)(row_keys(0, 20_000), jnp.broadcast_to(logits, (20_000, 5)))
    )
    freq = np.bincount(draws, minlength=5) / len(draws)
    assert freq[1] == freq[4] == 0
    np.testing.assert_allclose(freq, probs, atol=0.015)  # ~4 sigma at n = 20000


def test_top_k_and_top_p_keep_the_same_sets_as_a_sorted_reference():
    rng = np.random.default_rng(0)
    scaled = jnp.asarray(rng.normal(size=(6, 300)) * 3, jnp.float32)
    top_k = jnp.asarray([0, 1, 5, 50, 0, 3])
    top_p = jnp.asarray([1.0, 1.0, 1.0, 0.5, 0.9, 0.2])
    kept = np.isfinite(np.asarray(jax.jit(filter_logits)(scaled, top_k, top_p)))
    for i in range(6):
        order = np.argsort(-np.asarray(scaled[i]))
        p = np.asarray(jax.nn.softmax(scaled[i]))[order]
        n_k = int(top_k[i]) or 300
        n_p = int(((np.cumsum(p) - p) < float(top_p[i])).sum()) if top_p[i] < 1 else 300
        expected = np.zeros(300, bool)
        expected[order[: min(n_k, n_p)]] = True
        np.testing.assert_array_equal(kept[i], expected)


def test_samplers_of_equal_configs_are_equal_and_share_one_jit_cache(model):
    cfg, params, sampler = model
    again = load_config(None, TINY).model
    assert again is not cfg
    assert Sampler(again) == sampler and hash(Sampler(again)) == hash(sampler)
    assert Sampler(load_config(None, TINY + ["model.width=64"]).model) != sampler
    # jit keys its cache on the static `self`: a new but equal sampler reuses the compiled program.
    from sato_jax.sampling.cache import make_cache_spec

    spec = make_cache_spec(cfg, 1, 1 + BUDGET, "model")  # the batch-1 tests' cache
    prompt = jnp.full((1, 1), vocab.BOS, jnp.int32)
    _, gstate = grammar.check_prefix(np.asarray(prompt)[:, 1:], uv=False)
    sampler._begin(params, random_points(1), prompt, gstate, spec=spec)
    size = Sampler._begin._cache_size()
    Sampler(again)._begin(params, random_points(1, seed=1), prompt, gstate, spec=spec)
    assert Sampler._begin._cache_size() == size
    other = load_config(None, TINY + ["model.mlp_ratio=4.0"]).model
    zeros = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), model_lib.param_shapes(other))
    Sampler(other)._begin(zeros, random_points(1), prompt, gstate, spec=spec)
    assert Sampler._begin._cache_size() == size + 1  # another config: another program


def test_a_scan_layers_model_samples_from_its_stacked_params_as_the_unrolled_one(model):
    # model.scan_layers: the sampler unstacks the params once and runs the unrolled blocks.
    cfg, params, sampler = model
    scanned_cfg = dataclasses.replace(cfg, scan_layers=True)
    stacked = layer_stacking.stack_layers(params, cfg)
    assert "level0_blocks" in stacked["decoder"]
    kw = dict(max_tokens=BUDGET, seed=3, chunk_tokens=12, compiler_options=FAST)
    points = random_points(2, 4)
    want = sampler.generate(params, points, **kw)
    got = Sampler(scanned_cfg).generate(stacked, points, **kw)
    np.testing.assert_array_equal(got.tokens, want.tokens)
