"""The pure train step, loss and optimizer (sato_jax.training.{loss,optimizer,train_step}) on the real model."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from train_helpers import SMALL_MODEL

from sato_jax.config import load_config
from sato_jax.tokenizer import vocab
from sato_jax.training.loop import sato_model_parts
from sato_jax.training.loss import masked_cross_entropy_sum
from sato_jax.training.optimizer import make_lr_schedule, make_optimizer
from sato_jax.training.sharding import batch_sharding, init_sharded_state
from sato_jax.training.train_step import make_init_state, make_train_step

TINY = SMALL_MODEL + [
    "data.window=24",
    "data.num_points=16",
    "train.batch_size=4",
]


def test_masked_cross_entropy_counts_only_unmasked_non_pad_targets():
    rng = np.random.default_rng(0)
    logits = rng.normal(size=(2, 5, 16)).astype(np.float32)
    targets = rng.integers(0, 16, (2, 5)).astype(np.int32)
    targets[1, 4] = vocab.PAD  # PAD never counts, even where the mask says so
    mask = np.ones((2, 5), bool)
    mask[0, 3:] = False
    logits_full = np.full((2, 5, vocab.PAD + 1), -1e9, np.float32)
    logits_full[..., :16] = logits
    loss_sum, count = masked_cross_entropy_sum(jnp.asarray(logits_full), targets, mask)
    log_p = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    picked = np.take_along_axis(log_p, np.minimum(targets, 15)[..., None], -1)[..., 0]
    keep = mask & (targets != vocab.PAD)
    assert float(count) == keep.sum() == 7
    np.testing.assert_allclose(float(loss_sum), -picked[keep].sum(), rtol=1e-5)


def test_cosine_schedule_warms_up_then_decays_from_lr_to_min_lr():
    cfg = load_config(
        None, ["train.steps=100", "train.warmup_steps=10", "train.lr=1e-4", "train.min_lr=1e-5"]
    )
    lr = make_lr_schedule(cfg.train)
    values = np.array([float(lr(s)) for s in range(101)])
    assert values[0] == pytest.approx(1e-5) and values[0] > 0  # warm-up starts at lr / warmup_steps
    assert np.all(np.diff(values[:11]) > 0) and values[10] == pytest.approx(1e-4)
    assert np.all(np.diff(values[10:]) <= 0) and values[100] == pytest.approx(1e-5)


def test_constant_schedule_is_flat_after_warmup():
    cfg = load_config(None, ["train.schedule=constant", "train.lr=1e-5", "train.warmup_steps=0"])
    lr = make_lr_schedule(cfg.train)
    assert [float(lr(s)) for s in (0, 1, 500, 25_000)] == pytest.approx([1e-5] * 4)


def test_weight_decay_skips_vectors_and_clipping_bounds_the_update():
    cfg = load_config(
        None, ["train.weight_decay=0.5", "train.clip_norm=1.0", "train.warmup_steps=0", "train.lr=0.1"]
    )
    opt = make_optimizer(cfg.train)
    params = {"w": jnp.ones((2, 2)), "b": jnp.ones((2,))}
    zero_grads = jax.tree.map(jnp.zeros_like, params)
    updates, _ = opt.update(zero_grads, opt.init(params), params)
    assert np.all(np.asarray(updates["w"]) < 0), "matrices decay towards 0 with zero gradient"
    assert np.all(np.asarray(updates["b"]) == 0), "vectors are not decayed"
    # Clipping: a huge gradient gives the same Adam update as its clipped version.
    big = {"w": jnp.full((2, 2), 1e6), "b": jnp.full((2,), 1e6)}
    clipped = jax.tree.map(lambda g: g / optax.global_norm(big), big)
    u_big, _ = opt.update(big, opt.init(params), params)
    u_clip, _ = opt.update(clipped, opt.init(params), params)
    np.testing.assert_allclose(np.asarray(u_big["w"]), np.asarray(u_clip["w"]), rtol=1e-5)


# The tests of the module fixture below: one xdist worker (--dist loadgroup) builds it once.
on_tiny_setup = pytest.mark.xdist_group("test_train_step_tiny_setup")


@pytest.fixture(scope="module")
def tiny_setup():
    cfg = load_config("configs/tiny.yaml", TINY)
    mesh = jax.sharding.Mesh(np.asarray(jax.devices()[:1]).reshape(1, 1, 1), ("data", "fsdp", "tensor"))
    parts = sato_model_parts(cfg.model, mesh)
    optimizer = make_optimizer(cfg.train)
    rng = np.random.default_rng(1)
    b, w = cfg.train.batch_size, cfg.data.window
    tokens = rng.integers(0, 4800, (b, w + 1)).astype(np.int32)
    mask = np.ones((b, w), bool)
    mask[1, 5:] = False  # unequal token counts per example: accumulation must weight tokens, not examples
    batch = {
        "inputs": tokens[:, :-1],
        "targets": tokens[:, 1:],
        "loss_mask": mask,
        "points": rng.normal(size=(b, cfg.data.num_points, 6)).astype(np.float32),
    }
    with jax.set_mesh(mesh):
        init_fn = make_init_state(parts.init, optimizer, w, cfg.data.num_points)
        state, shardings, _ = init_sharded_state(init_fn, parts.param_shardings, optimizer, mesh, seed=0)
    steps = {}
    for accum in (1, 2):
        steps[accum] = jax.jit(
            make_train_step(parts.apply, optimizer, make_lr_schedule(cfg.train), accum, mesh)
        )
    return cfg, mesh, state, batch, steps


@on_tiny_setup
def test_grad_accumulation_equals_the_full_batch_step(tiny_setup):
    cfg, mesh, state, batch, steps = tiny_setup
    with jax.set_mesh(mesh):
        batch = {k: jax.device_put(v, batch_sharding(mesh)) for k, v in batch.items()}
        full_state, full_metrics = steps[1](state, batch)
        acc_state, acc_metrics = steps[2](state, batch)
    assert int(full_state["step"]) == int(acc_state["step"]) == 1
    assert float(full_metrics["tokens"]) == float(acc_metrics["tokens"]) == 4 * 24 - 19
    np.testing.assert_allclose(float(acc_metrics["loss"]), float(full_metrics["loss"]), rtol=1e-6)
    np.testing.assert_allclose(float(acc_metrics["grad_norm"]), float(full_metrics["grad_norm"]), rtol=1e-5)
    # Adam divides by |g| + eps: where a gradient is ~eps, float rounding of the summed micro-batches
    # moves that element's update by a sizeable fraction of lr. Allow such rare elements (< 0.1 %)
    # up to 0.2 · lr; every other element must agree to rtol 1e-4 / atol 1e-7.
    lr0 = float(make_lr_schedule(cfg.train)(0))
    for a, b in zip(jax.tree.leaves(acc_state["params"]), jax.tree.leaves(full_state["params"])):
        a, b = np.asarray(a), np.asarray(b)
        off = ~np.isclose(a, b, rtol=1e-4, atol=1e-7)
        assert off.mean() < 1e-3, f"{off.sum()} of {off.size} params differ"
        np.testing.assert_allclose(a, b, rtol=0, atol=0.2 * lr0)
    moved = [
        not np.array_equal(a, b)
        for a, b in zip(jax.tree.leaves(full_state["params"]), jax.tree.leaves(state["params"]))
    ]
    assert any(moved), "one step must change the params"


def test_the_guard_inside_the_optimizer_and_the_select_after_it_give_the_same_step():
    """make_train_step's two guard paths — FiniteGuarded (the flag into the update) and any other
    optax optimizer (a select between old and new state) — the same state, finite or not; on a toy
    apply function (the real model's NaN case: the test below)."""
    cfg = load_config(None, ["train.warmup_steps=0", "train.lr=0.01", "train.weight_decay=0.1"])
    guarded = make_optimizer(cfg.train)
    plain = optax.GradientTransformation(guarded.init, lambda g, s, p=None: guarded.update(g, s, p))
    assert not isinstance(plain, type(guarded))

    def apply(params, tokens, points):  # logits [B, L, 16] from an embedding and the clouds' mean
        return params["embed"][tokens] + points.mean(axis=(1, 2))[:, None, None] * params["scale"]

    rng = np.random.default_rng(3)
    params = {"embed": jnp.asarray(rng.normal(size=(16, 16)), jnp.float32), "scale": jnp.ones((16,))}
    state = {"step": jnp.zeros((), jnp.int32), "params": params, "opt_state": guarded.init(params)}
    batch = {
        "inputs": rng.integers(0, 16, (2, 5)).astype(np.int32),
        "targets": rng.integers(0, 16, (2, 5)).astype(np.int32),
        "loss_mask": np.ones((2, 5), bool),
        "points": rng.normal(size=(2, 7, 6)).astype(np.float32),
    }
    schedule = make_lr_schedule(cfg.train)
    for points_scale in (1.0, np.nan):  # a finite step, then one whose loss is NaN
        batch["points"] = batch["points"] * points_scale
        got, got_metrics = jax.jit(make_train_step(apply, guarded, schedule))(state, batch)
        want, want_metrics = jax.jit(make_train_step(apply, plain, schedule))(state, batch)
        assert bool(got_metrics["finite"]) == bool(want_metrics["finite"]) == (points_scale == 1.0)
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-9)
        if points_scale == 1.0:
            assert int(got["step"]) == 1 and not np.array_equal(got["params"]["embed"], params["embed"])
            state = got
        else:
            for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(state)):
                assert np.asarray(a).tobytes() == np.asarray(b).tobytes()


@on_tiny_setup
def test_non_finite_loss_leaves_the_state_unchanged_and_reports_it(tiny_setup):
    cfg, mesh, state, batch, steps = tiny_setup
    params = state["params"]
    first = jax.tree_util.tree_leaves_with_path(params)[0][0]
    poisoned = jax.tree_util.tree_map_with_path(lambda p, x: x * jnp.nan if p == first else x, params)
    bad_state = {**state, "params": poisoned}
    with jax.set_mesh(mesh):
        batch = {k: jax.device_put(v, batch_sharding(mesh)) for k, v in batch.items()}
        new_state, metrics = steps[1](bad_state, batch)
    assert not bool(metrics["finite"])
    assert int(new_state["step"]) == 0
    # Params (the poisoned leaf's NaNs included) and optimizer state: bit for bit the input's.
    for part in ("params", "opt_state"):
        got, want = jax.tree.leaves(new_state[part]), jax.tree.leaves(bad_state[part])
        assert len(got) == len(want) > 0, part
        for a, b in zip(got, want):
            a, b = np.asarray(a), np.asarray(b)
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), part


def test_the_train_step_names_its_parts_for_a_profile():
    """Named scopes (jax.named_scope) reach the lowered program's op names: what a trace shows."""
    import re

    cfg = load_config(
        "configs/tiny.yaml", ["data.window=6", "data.num_points=32"]
    )  # levels [1,1,1], shortening [3]
    mesh = jax.sharding.Mesh(np.asarray(jax.devices()[:1]).reshape(1, 1, 1), ("data", "fsdp", "tensor"))
    parts = sato_model_parts(cfg.model, mesh)
    optimizer = make_optimizer(cfg.train)
    init_fn = make_init_state(parts.init, optimizer, cfg.data.window, cfg.data.num_points)
    state = jax.eval_shape(init_fn, jax.random.PRNGKey(0))
    b, w, p = 1, cfg.data.window, cfg.data.num_points
    batch = {
        "inputs": jax.ShapeDtypeStruct((b, w), jnp.int32),
        "targets": jax.ShapeDtypeStruct((b, w), jnp.int32),
        "loss_mask": jax.ShapeDtypeStruct((b, w), jnp.bool_),
        "points": jax.ShapeDtypeStruct((b, p, 6), jnp.float32),
    }
    step = jax.jit(make_train_step(parts.apply, optimizer, make_lr_schedule(cfg.train)))
    with jax.set_mesh(mesh):
        text = step.lower(state, batch).as_text(debug_info=True)
    names = r"(encoder|level\d|shorten\d|upsample\d|cross_attention|loss|optimizer_update)"
    scopes = set(re.findall(rf"[/(]{names}[/)]", text))  # e.g. jit(train_step)/jvp(loss)/add
    assert scopes == {
        "encoder", "level0", "level1", "level2", "shorten0", "upsample0", "cross_attention", "loss",
        "optimizer_update",
    }  # fmt: skip
