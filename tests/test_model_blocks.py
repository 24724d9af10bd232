"""Block pieces: the SwiGLU activation and its hand-written VJP; what the remat policies keep."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.ad_checkpoint import print_saved_residuals

from sato_jax.model.blocks import DecoderBlock, remat_block, swiglu


def _rand(shape, seed=0):
    return jnp.asarray(np.random.default_rng(seed).normal(size=shape), jnp.float32)


def test_swiglu_and_its_hand_written_gradient_equal_autodiff_of_silu_gate_times_up():
    gate, up, d_out = _rand((3, 7, 16), 50) * 4, _rand((3, 7, 16), 51), _rand((3, 7, 16), 52)
    out, vjp = jax.vjp(swiglu, gate, up)
    ref_out, ref_vjp = jax.vjp(lambda g, u: jax.nn.silu(g) * u, gate, up)
    np.testing.assert_allclose(out, ref_out, atol=1e-6)
    for grad, ref_grad in zip(vjp(d_out), ref_vjp(d_out)):
        np.testing.assert_allclose(grad, ref_grad, atol=1e-5)


def _block_loss(policy: str):
    """(loss(params, x), params, x) of one remat'd decoder block (width 32, MLP hidden 128)."""
    block = remat_block(DecoderBlock, policy, static_argnums=(4,))(32, 32, 2)
    x, cond = _rand((1, 8, 32), 60), _rand((1, 4, 32), 61)
    positions = jnp.arange(8, dtype=jnp.int32)[None]
    params = block.init(jax.random.PRNGKey(0), x, positions, cond, None)  # None: sliding_window
    return (lambda p, x: jnp.sum(block.apply(p, x, positions, cond, None) ** 2)), params, x


def _saved_residual_lines(policy: str, capsys) -> list[str]:
    """What the backward pass of that block keeps (``print_saved_residuals``' lines)."""
    loss, params, x = _block_loss(policy)
    capsys.readouterr()
    print_saved_residuals(loss, params, x)
    return capsys.readouterr().out.splitlines()


def test_narrow_dots_policy_keeps_q_recomputes_the_mlp_hidden_pair_and_gives_equal_gradients(capsys):
    hidden, query = "f32[1,8,128]", "f32[1,8,2,16]"  # an MLP input projection; q of the self-attention
    every_dot = _saved_residual_lines("dots_saveable", capsys)
    narrow = _saved_residual_lines("narrow_dots_saveable", capsys)
    nothing = _saved_residual_lines("full", capsys)
    assert any(hidden in line for line in every_dot) and any(query in line for line in every_dot)
    assert any(query in line for line in narrow) and not any(hidden in line for line in narrow)
    assert not any(hidden in line or query in line for line in nothing)
    loss, params, x = _block_loss("narrow_dots_saveable")
    want_loss, _, _ = _block_loss("full")  # rematerialise everything: the same gradients
    for got, want in zip(
        jax.tree.leaves(jax.jit(jax.grad(loss))(params, x)),
        jax.tree.leaves(jax.jit(jax.grad(want_loss))(params, x)),
    ):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
