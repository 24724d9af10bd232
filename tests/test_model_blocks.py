"""Block pieces: the SwiGLU activation and its hand-written VJP."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sato_jax.model.blocks import swiglu


def _rand(shape, seed=0):
    return jnp.asarray(np.random.default_rng(seed).normal(size=shape), jnp.float32)


def test_swiglu_and_its_hand_written_gradient_equal_autodiff_of_silu_gate_times_up():
    gate, up, d_out = _rand((3, 7, 16), 50) * 4, _rand((3, 7, 16), 51), _rand((3, 7, 16), 52)
    out, vjp = jax.vjp(swiglu, gate, up)
    ref_out, ref_vjp = jax.vjp(lambda g, u: jax.nn.silu(g) * u, gate, up)
    np.testing.assert_allclose(out, ref_out, atol=1e-6)
    for grad, ref_grad in zip(vjp(d_out), ref_vjp(d_out)):
        np.testing.assert_allclose(grad, ref_grad, atol=1e-5)
