"""The two parameter layouts of ``model.scan_layers`` and the pure conversions between them.

*Unrolled* (``scan_layers: false``): one subtree per block, ``decoder/level{i}_block{j}`` and
``encoder/layer{i}``. *Stacked* (``scan_layers: true``, MaxText's scan_layers): the blocks of
each level are one ``nn.scan`` whose parameters are the unrolled blocks' stacked on a leading
axis of logical name "layers": ``decoder/level{i}_blocks`` (size ``levels[i]``) and
``encoder/layers`` (size ``encoder.num_layers``), with the same subtree below. Everything else
(embeddings, shortening, the encoder's ``cross`` block, norms, head) is the same in both.

``stack_layers(params, cfg)`` and ``unstack_layers(params, cfg)`` convert a params tree (or a
tree whose leaves mirror it, e.g. Adam's moments or gradients); leaves may be arrays or
``jax.ShapeDtypeStruct`` (shapes, dtypes and NamedShardings follow: the "layers" axis is never
sharded). ``to_layout`` converts to a config's layout when needed, ``layout_of`` reads a tree's
layout from its keys alone (so it works on checkpoint metadata too).
"""

from __future__ import annotations

import re
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

STACKED, UNROLLED, EITHER = "stacked", "unrolled", "either"

_STACKED_NAME = re.compile(r"level\d+_blocks$")


def stacked_groups(cfg) -> list[tuple[str, str, list[str]]]:
    """``(parent, stacked name, unrolled names)`` of every group of identical blocks of ``cfg``."""
    groups = [
        ("decoder", f"level{i}_blocks", [f"level{i}_block{j}" for j in range(n)])
        for i, n in enumerate(cfg.levels)
        if n
    ]
    if cfg.encoder.num_layers:
        groups.append(("encoder", "layers", [f"layer{i}" for i in range(cfg.encoder.num_layers)]))
    return groups


def loops_over_layers(cfg) -> bool:
    """True when ``cfg`` runs some group of two or more blocks as one scanned loop body.

    XLA's ``cost_analysis()`` counts a ``while`` body once, not once per trip, so the compiled
    FLOPs and bytes of such a program undercount it (by about the number of layers per group).
    """
    return bool(cfg.scan_layers) and any(len(names) > 1 for _, _, names in stacked_groups(cfg))


def _keys(tree: Any, parent: str) -> set[str]:
    sub = tree.get(parent) if hasattr(tree, "get") else None
    return set(sub.keys()) if hasattr(sub, "keys") else set()


def layout_of(params: Any, cfg) -> str:
    """STACKED, UNROLLED, or EITHER (``cfg`` has no blocks to stack: both layouts are one)."""
    groups = stacked_groups(cfg)
    if not groups:
        return EITHER
    stacked = any(name in _keys(params, parent) for parent, name, _ in groups)
    unrolled = any(names[0] in _keys(params, parent) for parent, _, names in groups)
    if stacked == unrolled:
        raise ValueError(
            "params are in neither the stacked nor the unrolled layout of this model "
            f"(decoder keys {sorted(_keys(params, 'decoder'))[:6]}, encoder keys {sorted(_keys(params, 'encoder'))[:6]})"
        )
    return STACKED if stacked else UNROLLED


def layout_of_config(cfg) -> str:
    """The layout the model of ``cfg`` creates."""
    if not stacked_groups(cfg):
        return EITHER
    return STACKED if cfg.scan_layers else UNROLLED


def is_stacked_path(path: tuple) -> bool:
    """Whether a key path of a params tree lies inside a stacked group (leading axis = layers)."""
    keys = [getattr(k, "key", None) for k in path]
    if len(keys) < 2:
        return False
    return (keys[0] == "decoder" and isinstance(keys[1], str) and bool(_STACKED_NAME.match(keys[1]))) or (
        keys[0] == "encoder" and keys[1] == "layers"
    )


def _sharding_with_layers(sharding, stacked: bool):
    if not isinstance(sharding, NamedSharding):
        return sharding
    spec = tuple(sharding.spec)
    spec = (None, *spec) if stacked else spec[1:]
    return NamedSharding(sharding.mesh, PartitionSpec(*spec))


def _stack(leaves: list) -> Any:
    first = leaves[0]
    if isinstance(first, jax.ShapeDtypeStruct):
        sharding = _sharding_with_layers(getattr(first, "sharding", None), stacked=True)
        return jax.ShapeDtypeStruct((len(leaves), *first.shape), first.dtype, sharding=sharding)
    if isinstance(first, np.ndarray):
        return np.stack(leaves)
    return jnp.stack(leaves)


def _unstack(leaf: Any, count: int) -> list:
    if leaf.shape[0] != count:
        raise ValueError(f"a stacked parameter has {leaf.shape[0]} layers, the config {count}")
    if isinstance(leaf, jax.ShapeDtypeStruct):
        sharding = _sharding_with_layers(getattr(leaf, "sharding", None), stacked=False)
        return [jax.ShapeDtypeStruct(leaf.shape[1:], leaf.dtype, sharding=sharding)] * count
    return [leaf[j] for j in range(count)]


def _copy_parents(params: dict) -> dict:
    return {k: (dict(v) if k in ("decoder", "encoder") else v) for k, v in params.items()}


def stack_layers(params: dict, cfg) -> dict:
    """Unrolled params (of the model of ``cfg``) → stacked; a new tree, the input is not changed."""
    if layout_of(params, cfg) == STACKED:
        raise ValueError("stack_layers: params are already stacked")
    out = _copy_parents(params)
    for parent, name, names in stacked_groups(cfg):
        blocks = [out[parent].pop(n) for n in names]
        out[parent][name] = jax.tree.map(lambda *leaves: _stack(list(leaves)), *blocks)
    return out


def unstack_layers(params: dict, cfg) -> dict:
    """Stacked params (of the model of ``cfg``) → unrolled; a new tree, the input is not changed."""
    if layout_of(params, cfg) == UNROLLED:
        raise ValueError("unstack_layers: params are already unrolled")
    out = _copy_parents(params)
    for parent, name, names in stacked_groups(cfg):
        stacked = out[parent].pop(name)
        count = len(names)
        per_leaf = jax.tree.map(lambda leaf, count=count: _unstack(leaf, count), stacked)
        treedef = jax.tree.structure(stacked)
        leaves = jax.tree.leaves(per_leaf, is_leaf=lambda x: isinstance(x, list))
        for j, block_name in enumerate(names):
            out[parent][block_name] = jax.tree.unflatten(treedef, [leaf[j] for leaf in leaves])
    return out


def to_layout(params: dict, cfg, layout: str | None = None) -> dict:
    """``params`` in ``layout`` (default: the layout of ``cfg``'s model), converted only if needed."""
    layout = layout or layout_of_config(cfg)
    have = layout_of(params, cfg)
    if EITHER in (layout, have) or have == layout:
        return params
    return stack_layers(params, cfg) if layout == STACKED else unstack_layers(params, cfg)


def unrolled(params: dict, cfg) -> dict:
    """``params`` in the unrolled layout (what the cached sampler runs), converted if stacked."""
    return to_layout(params, cfg, UNROLLED)


def _is_params_like(x: Any) -> bool:
    return isinstance(x, dict) and "decoder" in x and "encoder" in x


def tree_to_layout(tree: Any, cfg, layout: str) -> Any:
    """Every params-shaped subtree of ``tree`` (a train state: params, Adam's mu and nu) in ``layout``."""
    return jax.tree.map(
        lambda x: to_layout(x, cfg, layout) if _is_params_like(x) else x, tree, is_leaf=_is_params_like
    )
