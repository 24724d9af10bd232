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
    q_segments: jax.Array | None = None,
    k_segments: jax.Array | None = None,
) -> jax.Array:
    """``jax.experimental.pallas.ops.tpu.splash_attention``: q [B, T, H, Dh], k, v [B, S, H, Dh].

    Causal (optionally banded: ``LocalMask`` with W−1 keys to the left) or full masks; lengths
    are padded to a multiple of 128 and padded keys excluded by segment ids. ``q_segments`` [B, T] /
    ``k_segments`` [B, S] int32 (packed rows; give both or neither): a key is visible only to the
    queries of its segment, on top of the mask — splash's own ``SegmentIds``. Without a causal mask
    a query whose segment has no key gets 0 with zero gradient (as :func:`attention.attend`'s other
    kernels). ``interpret``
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

    if (q_segments is None) != (k_segments is None):
        raise ValueError("splash_attention: give both q_segments and k_segments, or neither")
    if q_segments is None and tk == num_keys and tq == num_queries:
        ids = None
    elif q_segments is None:  # padding only: padded keys in segment 1, everything else in 0
        padded_keys = (jnp.arange(tk) >= num_keys).astype(jnp.int32)
        ids = (jnp.zeros((batch, tq), jnp.int32), jnp.broadcast_to(padded_keys, (batch, tk)))
    else:
        ids, seen = _packed_segment_ids(q_segments, k_segments, tq, tk, causal)

    def local(qh, kh, vh, *segment_ids):  # per shard: [B_local, H_local, T, Dh], [B_local, T / S]
        if not segment_ids:
            return jax.vmap(kernel)(qh, kh, vh)
        segments = sk.SegmentIds(q=segment_ids[0], kv=segment_ids[1])
        return jax.vmap(kernel)(qh, kh, vh, segment_ids=segments)

    args = (q * jnp.asarray(head_dim**-0.5, q.dtype), tq), (k, tk), (v, tk)
    args = tuple(head_major(x, length) for x, length in args) + (() if ids is None else ids)
    if mesh_spec is not None:
        # A Pallas call is opaque to the SPMD partitioner: run it per shard (batch over data × fsdp,
        # heads over tensor, as the logical-axis rules shard the activations).
        rows_spec = jax.sharding.PartitionSpec(mesh_spec[0], None)
        specs = (mesh_spec,) * 3 + (() if ids is None else (rows_spec, rows_spec))
        if ids is not None and jax.sharding.AxisType.Explicit in jax.sharding.get_abstract_mesh().axis_types:
            # An explicit-axes mesh: shard_map takes its inputs only in the specs it names.
            args = args[:3] + tuple(jax.reshard(x, rows_spec) for x in ids)
        local = jax.shard_map(local, in_specs=specs, out_specs=mesh_spec, check_vma=False)
    out = jnp.swapaxes(local(*args)[:, :, :num_queries], 1, 2).astype(q.dtype)
    if q_segments is not None and not causal:
        out = jnp.where(seen[:, :, None, None], out, jnp.zeros((), out.dtype))
    return out


def _packed_segment_ids(q_segments, k_segments, tq: int, tk: int, causal: bool):
    """Splash's (q ids [B, tq], kv ids [B, tk]) int32 for packed rows, padded with an id no real
    token has (int32 min), and, for a full mask, which queries see a key (``seen`` [B, T] bool;
    causal: None, a query always sees itself). The kernel's rows that see no key come out finite
    (the Pallas interpreter's check: tests/test_model_blockwise.py); they are zeroed after."""
    pad = jnp.iinfo(jnp.int32).min
    q_ids, k_ids = q_segments.astype(jnp.int32), k_segments.astype(jnp.int32)
    padded = (
        jnp.pad(q_ids, ((0, 0), (0, tq - q_ids.shape[1])), constant_values=pad),
        jnp.pad(k_ids, ((0, 0), (0, tk - k_ids.shape[1])), constant_values=pad),
    )
    seen = None if causal else jnp.any(q_ids[:, :, None] == k_ids[:, None, :], axis=-1)
    return padded, seen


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
