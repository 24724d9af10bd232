"""Weight projections: ``project`` (an einsum with a hand-written VJP), parameters with logical axes.

Every matmul of the model against a weight goes through :func:`project` or :func:`project_each`;
every parameter is created with :func:`logical_param` (logical axis names for sharding) and most
with :func:`fan_in_init`. :class:`Dense` is the plain 2-D projection layer built from them.
"""

from __future__ import annotations

import functools
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.ad_checkpoint import checkpoint_name

from sato_jax.model.platform import compile_platform

Dtype = Any
# Checkpoint names of the two widest projections, which the remat policy "narrow_dots_saveable"
# recomputes (``blocks._POLICIES``): the MLP's hidden pair and a head group's K/V of the points.
MLP_HIDDEN, GROUP_KV = "mlp_hidden", "group_kv"


def fan_in_init(in_axis, out_axis):
    """Truncated-normal initializer with variance 1 / fan-in over ``in_axis`` (one axis or a tuple)."""
    return nn.initializers.variance_scaling(
        1.0, "fan_in", "truncated_normal", in_axis=in_axis, out_axis=out_axis
    )


def logical_param(module: nn.Module, name: str, init, shape: tuple[int, ...], axes, dtype) -> jax.Array:
    """A parameter annotated with logical axes (returned unboxed)."""
    return module.param(name, nn.with_logical_partitioning(init, axes), shape, dtype)


def _expand_ellipsis(spec: str, x_ndim: int) -> str:
    """``"...d,df->...f"`` → ``"ABd,df->ABf"`` for a rank-3 x (explicit letters for the VJP's specs)."""
    if "..." not in spec:
        return spec
    x_spec = spec.split(",")[0]
    n = x_ndim - (len(x_spec) - 3)
    letters = "".join(c for c in "ABCDEFGHIJKLMNOPQRSTUVWXYZ" if c not in spec)[:n]
    return spec.replace("...", letters)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 3))
def _project(spec: str, x: jax.Array, kernel: jax.Array, out_dtype) -> jax.Array:
    return jnp.einsum(spec, x, kernel, preferred_element_type=out_dtype)


def _project_fwd(spec, x, kernel, out_dtype):
    return _project(spec, x, kernel, out_dtype), (x, kernel)


def _project_bwd(spec, out_dtype, residuals, grad):
    x, kernel = residuals
    inputs, out = spec.split("->")
    x_spec, kernel_spec = inputs.split(",")
    grad = grad.astype(x.dtype)
    d_x = jnp.einsum(f"{out},{kernel_spec}->{x_spec}", grad, kernel)
    # The smaller operand goes first, its kernel dimensions leading the einsum's output: XLA's
    # dot then transposes only it; the kernel-sized result is transposed into place after.
    (a, a_spec), (b, b_spec) = sorted(((x, x_spec), (grad, out)), key=lambda pair: pair[0].size)
    natural = "".join(c for c in a_spec if c in kernel_spec) + "".join(
        c for c in b_spec if c in kernel_spec and c not in a_spec
    )
    d_kernel = jnp.einsum(f"{a_spec},{b_spec}->{natural}", a, b)
    d_kernel = jnp.transpose(d_kernel, [natural.index(c) for c in kernel_spec])
    return d_x.astype(x.dtype), d_kernel.astype(kernel.dtype)


_project.defvjp(_project_fwd, _project_bwd)


def project(
    spec: str, x: jax.Array, kernel: jax.Array, out_dtype=None, name: str = "projection"
) -> jax.Array:
    """``jnp.einsum(spec, x, kernel)`` for an activation x and a weight kernel, same result.

    Its VJP is written out as two einsums, d_x = grad·kernel and d_kernel = x·grad, the latter
    with the smaller of x and grad as the operand XLA:CPU transposes. Autodiff's transposed
    dot_general often makes it copy the larger one (e.g. the [tokens, 4·D] gradient of an MLP
    up-projection): 1.5× faster weight-gradient matmuls for a [4104, 256] × [256, 2048] projection.
    ``out_dtype``: ``preferred_element_type`` of the forward einsum (e.g. float32 logits).
    The output is named ``name`` ("projection" unless the caller says otherwise) for the remat
    policies (``blocks.remat_block``): the custom_vjp hides the dot_general from
    ``jax.checkpoint_policies.dots_saveable``.
    """
    return checkpoint_name(_project(_expand_ellipsis(spec, x.ndim), x, kernel, out_dtype), name)


def project_each(
    spec: str,
    x: jax.Array,
    stacked_kernel: jax.Array,
    stacked: bool | None = None,
    name: str = "projection",
) -> tuple[jax.Array, ...]:
    """``project(spec, x, kernel)`` for each kernel of a stack [S, ...] (e.g. q, k, v), as a tuple.

    ``stacked`` (default: on a TPU mesh, :func:`~sato_jax.model.platform.compile_platform`): one
    einsum over the whole stack, sliced — one wide matmul for the MXU, and one fusion for the TPU
    compiler to lower instead of S (its compile time goes by the count of large fusions:
    docs/tpu.md). Elsewhere separate projections: autodiff turns each output slice into a
    zero-padded stack-sized gradient and sums them, three full passes over a [S, B, T, ...] buffer
    (~5 % of the small-config step on XLA:CPU); separately, d_x is a sum of S matmuls and only the
    small kernel gradient is stacked. Same values either way. ``name``: see :func:`project`.
    """
    if stacked is None:
        stacked = compile_platform() == "tpu"
    if not stacked:
        return tuple(project(spec, x, stacked_kernel[i], name=name) for i in range(stacked_kernel.shape[0]))
    inputs, out = spec.split("->")
    x_spec, kernel_spec = inputs.split(",")
    axis = next(c for c in "szyxwvu" if c not in spec)  # a letter for the stack axis
    both = project(f"{x_spec},{axis}{kernel_spec}->{axis}{out}", x, stacked_kernel, name=name)
    return tuple(both[i] for i in range(stacked_kernel.shape[0]))


DENSE_INIT = fan_in_init(0, 1)  # Dense's kernel: [in, out], variance 1 / in


class _NamedParam(nn.Module):
    """One parameter ``param_name`` of a module named like a layer (see :func:`layer_param`)."""

    param_name: str
    initializer: Any
    shape: tuple[int, ...]
    axes: tuple
    dtype: Any

    @nn.compact
    def __call__(self) -> jax.Array:
        return logical_param(self, self.param_name, self.initializer, self.shape, self.axes, self.dtype)


def layer_param(layer_name: str, param_name: str, init, shape, axes, dtype) -> jax.Array:
    """The parameter a layer named ``layer_name`` would hold as ``param_name`` (same path, same
    init), for a parent that applies the layer's math itself — inside a ``lax.scan``, where a Flax
    layer cannot be called. Call it from the parent's compact method."""
    return _NamedParam(param_name, init, tuple(shape), tuple(axes), dtype, name=layer_name)()


class Dense(nn.Module):
    """y = x @ W for 2-D kernels with logical axes ``axes = (in, out)`` (no bias)."""

    features: int
    axes: tuple[str, str]
    dtype: Dtype = jnp.float32
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        kernel = logical_param(
            self, "kernel", DENSE_INIT, (x.shape[-1], self.features), self.axes, self.param_dtype
        )
        return project("...d,df->...f", x.astype(self.dtype), kernel.astype(self.dtype))
