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

    ref_outs, ref_vjp = jax.vjp(stacked, x, kernel)
    d_outs = tuple(_rand(out.shape, 42 + i) for i, out in enumerate(ref_outs))
    # Separate projections (the CPU default) and one einsum over the stack (the TPU default).
    for one_einsum in (False, True):
        outs, vjp = jax.vjp(lambda a, b, s=one_einsum: project_each("btd,dhk->bthk", a, b, s), x, kernel)
        for out, ref_out in zip(outs, ref_outs, strict=True):
            np.testing.assert_allclose(out, ref_out, atol=1e-5)
        for grad, ref_grad in zip(vjp(d_outs), ref_vjp(d_outs)):
            np.testing.assert_allclose(grad, ref_grad, atol=1e-4)
    jaxpr = str(jax.make_jaxpr(lambda a, b: project_each("btd,dhk->bthk", a, b, True))(x, kernel))
    assert jaxpr.count("dot_general") == 1  # one matmul for the whole stack


def test_project_each_is_one_einsum_on_a_tpu_mesh_and_separate_on_this_cpu():
    from conftest import require_libtpu

    from sato_jax.aot.topology import topology_devices
    from sato_jax.model.mesh_axes import MeshConfig
    from sato_jax.training.device_mesh import build_device_mesh

    x, kernel = _rand((2, 5, 8), 40), _rand((3, 8, 2, 4), 41)

    def matmuls():
        return str(jax.make_jaxpr(lambda a, b: project_each("btd,dhk->bthk", a, b))(x, kernel)).count(
            "dot_general"
        )

    assert matmuls() == 3
    require_libtpu()
    with jax.set_mesh(build_device_mesh(MeshConfig(data=-1), devices=topology_devices("v5e:2x2"))):
        assert matmuls() == 1
