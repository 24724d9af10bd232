"""model.scan_layers: the scanned model equals the unrolled one, and the two layouts convert both ways."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import NamedSharding, PartitionSpec
from tiny_model import random_params

import sato_jax.model as model_lib
from sato_jax.model import layer_stacking
from sato_jax.model.config import EncoderConfig, ModelConfig
from sato_jax.training.optimizer import _decay_mask


def _cfg(scan: bool, remat: str = "full") -> ModelConfig:
    return ModelConfig(
        width=16,
        heads=2,
        levels=[2, 3, 2],
        shortening=[3],
        mlp_ratio=2.0,
        remat=remat,
        scan_layers=scan,
        attention_impl="dense",
        encoder=EncoderConfig(width=16, heads=2, num_latents=4, num_layers=2, mlp_ratio=2.0),
    )


def _close(a, b):
    """Leaf by leaf within float32 reassociation: 1e-5 of each leaf's largest entry."""
    for (path, x), y in zip(jax.tree_util.tree_leaves_with_path(a), jax.tree.leaves(b), strict=True):
        y = np.asarray(y)
        np.testing.assert_allclose(
            np.asarray(x), y, rtol=1e-5, atol=1e-5 * np.abs(y).max(), err_msg=str(path)
        )


def test_the_scanned_model_has_the_unrolled_logits_and_gradients_packed_and_windowed():
    # Remat inside the scan against the plain unrolled blocks (remat changes no value).
    unrolled_cfg, scanned_cfg = _cfg(False, remat="none"), _cfg(True, remat="full")
    params = random_params(unrolled_cfg, seed=3)
    stacked = layer_stacking.stack_layers(params, unrolled_cfg)
    rng = np.random.default_rng(0)
    tokens = jnp.asarray(rng.integers(0, 200, (2, 15)), jnp.int32)
    segment_ids = jnp.asarray([[1] * 6 + [2] * 6 + [0] * 3, [1] * 9 + [2] * 3 + [0] * 3], jnp.int32)
    points = jnp.asarray(rng.normal(size=(2, 2, 8, 6)), jnp.float32)  # one cloud per segment slot
    weights = jnp.asarray(rng.normal(size=(2, 15, unrolled_cfg.vocab_size)), jnp.float32)

    def run(cfg, p):
        module = model_lib.SatoModel(cfg)

        def loss(p):
            logits = module.apply({"params": p}, tokens, points, (4, 2), segment_ids)
            return jnp.sum(jnp.where(jnp.isfinite(logits), logits, 0.0) * weights), logits

        return jax.jit(jax.value_and_grad(loss, has_aux=True))(p)

    (loss_u, logits_u), grads_u = run(unrolled_cfg, params)
    (loss_s, logits_s), grads_s = run(scanned_cfg, stacked)
    assert jax.tree.structure(grads_s) == jax.tree.structure(model_lib.param_shapes(scanned_cfg))
    np.testing.assert_array_equal(np.isfinite(logits_u), np.isfinite(logits_s))
    finite = np.isfinite(np.asarray(logits_u))
    np.testing.assert_allclose(
        np.asarray(logits_s)[finite], np.asarray(logits_u)[finite], rtol=2e-5, atol=2e-6
    )
    np.testing.assert_allclose(float(loss_s), float(loss_u), rtol=1e-5)
    _close(layer_stacking.unstack_layers(grads_s, unrolled_cfg), grads_u)
    assert float(jnp.abs(grads_u["decoder"]["level1_block2"]["mlp_block"]["wo"]).max()) > 0


def test_stack_and_unstack_are_inverse_and_give_the_scanned_models_tree():
    unrolled_cfg, scanned_cfg = _cfg(False), _cfg(True)
    params = random_params(unrolled_cfg)
    stacked = layer_stacking.stack_layers(params, unrolled_cfg)
    shapes = model_lib.param_shapes(scanned_cfg)
    assert jax.tree.structure(stacked) == jax.tree.structure(shapes)
    assert jax.tree.map(lambda x: x.shape, stacked) == jax.tree.map(lambda x: x.shape, shapes)
    assert stacked["decoder"]["level1_blocks"]["mlp_block"]["wo"].shape == (3, 32, 16)
    np.testing.assert_array_equal(
        stacked["encoder"]["layers"]["attn_norm"]["scale"][1],
        params["encoder"]["layer1"]["attn_norm"]["scale"],
    )
    back = layer_stacking.unstack_layers(stacked, scanned_cfg)
    assert jax.tree.structure(back) == jax.tree.structure(params)
    assert all(jax.tree.leaves(jax.tree.map(lambda a, b: bool((a == b).all()), back, params)))
    assert layer_stacking.layout_of(stacked, unrolled_cfg) == layer_stacking.STACKED
    assert layer_stacking.layout_of(params, scanned_cfg) == layer_stacking.UNROLLED
    assert layer_stacking.to_layout(params, unrolled_cfg) is params
    assert layer_stacking.unrolled(params, scanned_cfg) is params
    with pytest.raises(ValueError, match="already stacked"):
        layer_stacking.stack_layers(stacked, unrolled_cfg)
    with pytest.raises(ValueError, match="already unrolled"):
        layer_stacking.unstack_layers(params, unrolled_cfg)


def test_stacked_params_carry_the_layers_axis_and_the_unrolled_block_axes():
    def specs(cfg):
        tree = model_lib.param_logical_axes(cfg)
        leaves = jax.tree_util.tree_leaves_with_path(tree, is_leaf=lambda x: isinstance(x, PartitionSpec))
        return {tuple(getattr(k, "key", k) for k in path): tuple(spec) for path, spec in leaves}

    unrolled, stacked = specs(_cfg(False)), specs(_cfg(True))
    first_block = {"level0_blocks": "level0_block0", "level1_blocks": "level1_block0"}
    first_block |= {"level2_blocks": "level2_block0", "layers": "layer0"}
    checked = 0
    for path, spec in stacked.items():
        if path[1] in first_block:  # stacked: "layers", then the unrolled block's axes
            assert spec == ("layers", *unrolled[(path[0], first_block[path[1]], *path[2:])]), path
            checked += 1
        else:
            assert spec == unrolled[path], path
    assert checked > 20
    assert stacked[("decoder", "level2_blocks", "mlp_block", "wi")] == ("layers", None, "embed", "mlp")
    assert model_lib.LOGICAL_AXIS_RULES[-1] == ("layers", None)


def test_abstract_params_convert_with_their_shardings_the_layers_axis_unsplit():
    cfg = _cfg(False)
    mesh = jax.sharding.Mesh(np.asarray(jax.devices()[:1]).reshape(1, 1, 1), ("data", "fsdp", "tensor"))
    shardings = model_lib.logical_sharding(model_lib.param_logical_axes(cfg), mesh)
    abstract = jax.tree.map(
        lambda s, sh: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh),
        model_lib.param_shapes(cfg),
        shardings,
    )
    stacked = layer_stacking.stack_layers(abstract, cfg)
    wo = stacked["decoder"]["level1_blocks"]["mlp_block"]["wo"]
    unrolled_wo = abstract["decoder"]["level1_block0"]["mlp_block"]["wo"]
    assert wo.shape == (3, *unrolled_wo.shape)
    assert isinstance(wo.sharding, NamedSharding)
    assert tuple(wo.sharding.spec) == (None, *unrolled_wo.sharding.spec)
    back = layer_stacking.unstack_layers(stacked, cfg)
    assert jax.tree.map(lambda a: (a.shape, a.sharding.spec), back) == jax.tree.map(
        lambda a: (a.shape, a.sharding.spec), abstract
    )


def test_weight_decay_masks_the_same_weights_in_both_layouts():
    cfg = _cfg(False)
    params = random_params(cfg)
    mask = _decay_mask(params)
    stacked_mask = _decay_mask(layer_stacking.stack_layers(params, cfg))
    # Norm scales [layers, D] stay undecayed, matrices [layers, ...] decayed, as unrolled.
    assert stacked_mask["decoder"]["level0_blocks"]["self_norm"]["scale"] is False
    assert stacked_mask["decoder"]["level0_blocks"]["mlp_block"]["wo"] is True
    expected = jax.tree.map(lambda *m: m[0], *[mask["decoder"][f"level1_block{j}"] for j in range(3)])
    assert stacked_mask["decoder"]["level1_blocks"] == expected
    assert stacked_mask["encoder"]["layers"] == mask["encoder"]["layer0"]


def test_a_config_without_blocks_to_stack_has_one_layout():
    cfg = dataclasses.replace(
        _cfg(True), levels=[0, 0, 0], encoder=EncoderConfig(width=16, heads=2, num_layers=0)
    )
    params = random_params(cfg)
    assert layer_stacking.layout_of(params, cfg) == layer_stacking.EITHER
    assert layer_stacking.to_layout(params, cfg, layer_stacking.UNROLLED) is params


def test_each_scan_runs_its_blocks_under_the_remat_policy():
    # MaxText's layout: nn.remat inside nn.scan, one scan per level and one for the encoder layers.
    cfg = _cfg(True, remat="full")
    params = layer_stacking.stack_layers(random_params(_cfg(False)), _cfg(False))
    module = model_lib.SatoModel(cfg)
    tokens, points = jnp.zeros((1, 6), jnp.int32), jnp.zeros((1, 8, 6), jnp.float32)
    jaxpr = jax.make_jaxpr(lambda p: module.apply({"params": p}, tokens, points))(params)
    found = []

    def walk(inner, in_scan):
        for eqn in inner.eqns:
            name = eqn.primitive.name
            found.append((name, in_scan))
            for sub in jax.extend.core.jaxprs_in_params(eqn.params):
                walk(sub, in_scan or name == "scan")

    walk(jaxpr.jaxpr, False)
    assert sum(name == "scan" for name, _ in found) == 4  # levels [2, 3, 2] and the encoder's layers
    assert sum(name == "remat2" and in_scan for name, in_scan in found) == 4
