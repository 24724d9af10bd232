"""Weight projections: project / project_each and their hand-written VJPs equal einsum."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sato_jax.model.projection import project, project_each


def _rand(shape, seed=0):
    return jnp.asarray(np.random.default_rng(seed).normal(size=shape), jnp.float32)


def test_project_and_its_hand_written_gradient_equal_einsum():
    cases = [
        ("...d,df->...f", (2, 5, 3, 8), (8, 6)),
        ("btd,sdf->btsf", (2, 5, 8), (2, 8, 6)),
        ("btd,sdhk->sbthk", (2, 5, 8), (3, 8, 2, 4)),
        ("bthk,hkd->btd", (2, 5, 2, 4), (2, 4, 8)),
        ("bjrd,rde->bje", (2, 5, 3, 8), (3, 8, 6)),
    ]
    for i, (spec, x_shape, kernel_shape) in enumerate(cases):
        x, kernel = _rand(x_shape, 10 + i), _rand(kernel_shape, 20 + i)
        out, vjp = jax.vjp(lambda a, b, s=spec: project(s, a, b), x, kernel)
        ref_out, ref_vjp = jax.vjp(lambda a, b, s=spec: jnp.einsum(s, a, b), x, kernel)
        np.testing.assert_allclose(out, ref_out, atol=1e-5)
        d_out = _rand(out.shape, 30 + i)
        for grad, ref_grad in zip(vjp(d_out), ref_vjp(d_out)):
            np.testing.assert_allclose(grad, ref_grad, atol=1e-4, err_msg=spec)


def test_project_each_and_its_gradient_equal_slices_of_the_stacked_einsum():
    x, kernel = _rand((2, 5, 8), 40), _rand((3, 8, 2, 4), 41)

    def stacked(a, b):
        out = jnp.einsum("btd,sdhk->sbthk", a, b)
        return out[0], out[1], out[2]

    outs, vjp = jax.vjp(lambda a, b: project_each("btd,dhk->bthk", a, b), x, kernel)
    ref_outs, ref_vjp = jax.vjp(stacked, x, kernel)
    for out, ref_out in zip(outs, ref_outs):
        np.testing.assert_allclose(out, ref_out, atol=1e-5)
    d_outs = tuple(_rand(out.shape, 42 + i) for i, out in enumerate(outs))
    for grad, ref_grad in zip(vjp(d_outs), ref_vjp(d_outs)):
        np.testing.assert_allclose(grad, ref_grad, atol=1e-4)
