"""Pallas splash attention (``splash``: compiled for a TPU mesh; interpret mode elsewhere, for tests)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from sato_jax.model.platform import compile_platform

# --- Pallas splash attention (TPU; interpret mode elsewhere) -------------------------------------


def splash_attention(
    q: jax.Array,
    k: jax.Array,
    v: jax.Array,
    *,
    causal: bool = True,
    sliding_window: int | None = None,
    interpret: bool | None = None,
    block: int = 512,
) -> jax.Array:
    """``jax.experimental.pallas.ops.tpu.splash_attention``: q [B, T, H, Dh], k, v [B, S, H, Dh].

    Causal (optionally banded: ``LocalMask`` with W−1 keys to the left) or full masks; lengths
    are padded to a multiple of 128 and padded keys excluded by segment ids. ``interpret``
    (default: unless the program is compiled for TPU devices — the current mesh's platform,
    :func:`~sato_jax.model.platform.compile_platform`, not the host's backend) runs the kernel in
    the Pallas interpreter — for tests on CPU.
    """
    from jax.experimental.pallas.ops.tpu.splash_attention import splash_attention_kernel as sk
    from jax.experimental.pallas.ops.tpu.splash_attention import splash_attention_mask as sm

    if interpret is None:
        interpret = compile_platform() != "tpu"
    batch, num_queries, heads, head_dim = q.shape
    num_keys = k.shape[1]
    tq, tk = -(-num_queries // 128) * 128, -(-num_keys // 128) * 128
    if causal and sliding_window is not None:
        mask = sm.LocalMask((tq, tk), window_size=(int(sliding_window) - 1, 0), offset=0)
    elif causal:
        mask = sm.CausalMask((tq, tk))
    else:
        mask = sm.FullMask((tq, tk))
    bq, bkv = math.gcd(block, tq), math.gcd(block, tk)
    sizes = sk.BlockSizes(
        block_q=bq,
        block_kv=bkv,
        block_kv_compute=bkv,
        block_q_dkv=bq,
        block_kv_dkv=bkv,
        block_kv_dkv_compute=bkv,
        block_q_dq=bq,
        block_kv_dq=bkv,
    )
    mesh_spec = _head_major_spec(batch, heads)
    local_heads = heads // _spec_size(mesh_spec, 1)
    kernel = sk.make_splash_mha(
        sm.MultiHeadMask([mask] * local_heads),
        block_sizes=sizes,
        head_shards=1,
        q_seq_shards=1,
        interpret=interpret,
    )

    def head_major(x, length):
        return jnp.pad(jnp.swapaxes(x, 1, 2), ((0, 0), (0, 0), (0, length - x.shape[1]), (0, 0)))

    def local(qh, kh, vh):  # per shard: [B_local, H_local, T, Dh]
        if tk == num_keys and tq == num_queries:
            return jax.vmap(kernel)(qh, kh, vh)
        rows = qh.shape[0]
        segments = sk.SegmentIds(
            q=jnp.zeros((rows, tq), jnp.int32),
            kv=jnp.broadcast_to((jnp.arange(tk) >= num_keys).astype(jnp.int32), (rows, tk)),
        )
        return jax.vmap(kernel)(qh, kh, vh, segment_ids=segments)

    if mesh_spec is not None:
        # A Pallas call is opaque to the SPMD partitioner: run it per shard (batch over data × fsdp,
        # heads over tensor, as the logical-axis rules shard the activations).
        local = jax.shard_map(local, in_specs=(mesh_spec,) * 3, out_specs=mesh_spec, check_vma=False)
    qh = head_major(q * jnp.asarray(head_dim**-0.5, q.dtype), tq)
    out = local(qh, head_major(k, tk), head_major(v, tk))
    return jnp.swapaxes(out[:, :, :num_queries], 1, 2).astype(q.dtype)


def _spec_size(spec, dim: int) -> int:
    """Shards of dimension ``dim`` under PartitionSpec ``spec`` on the current mesh (1: none)."""
    if spec is None or spec[dim] is None:
        return 1
    mesh = jax.sharding.get_abstract_mesh()
    names = (spec[dim],) if isinstance(spec[dim], str) else spec[dim]
    return math.prod(mesh.shape[n] for n in names)


def _head_major_spec(batch: int, heads: int):
    """PartitionSpec of head-major [B, H, T, Dh] activations on the current mesh, or None (no mesh,
    one device). Mesh axes that do not divide their dimension are dropped (that one replicated)."""
    from jax.sharding import PartitionSpec

    from sato_jax.model.partitioning import LOGICAL_AXIS_RULES, _mesh_spec_for

    mesh = jax.sharding.get_abstract_mesh()
    if mesh is None or mesh.empty or mesh.size == 1:
        return None
    spec = _mesh_spec_for(PartitionSpec("batch", "heads", None, None), mesh, LOGICAL_AXIS_RULES)
    entries = list(spec)
    for dim, size in ((0, batch), (1, heads)):
        if size % _spec_size(PartitionSpec(*entries), dim):
            entries[dim] = None
    return PartitionSpec(*entries)
