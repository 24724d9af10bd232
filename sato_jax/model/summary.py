"""Parameter table of a config's model, computed with ``jax.eval_shape`` (no allocation).

    python -m sato_jax.model.summary --config configs/sato_0p5b.yaml [--set model.width=512] [--json]
    python -m sato_jax.model.summary --config configs/stage1_tri.yaml --sharding [--devices 8]
    python -m sato_jax.model.summary --config configs/stage1_tri.yaml --write-sharding FILE.json

Prints one row per module (encoder / decoder parts, grouped by level) with parameter
counts and bytes in ``param_dtype``; ``--json`` prints one JSON object with at least
``decoder_params``, ``encoder_params`` and ``total_params``. ``--sharding`` prints every
parameter's shape, logical axes and PartitionSpec on the config's mesh (``mesh.*`` with -1
resolved for ``--devices``), from the one rules table (``model/partitioning.py``);
``--write-sharding`` writes the same as JSON (the golden file ``tests/golden/`` compares against).
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import re
import sys

import jax

from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.config_files import add_config_arguments, load_sections, or_print_error
from sato_jax.config_schema import ConfigError
from sato_jax.mesh import output_path_problem
from sato_jax.model.config import ModelConfig
from sato_jax.model.mesh_axes import MESH_AXES, MeshConfig, resolve_mesh_shape
from sato_jax.model.model import param_logical_axes, param_shapes
from sato_jax.model.partitioning import logical_to_mesh_spec

# The config sections this CLI reads (the others of a full config file are tolerated).
SECTIONS = {"model": ModelConfig, "mesh": MeshConfig}


def _group_name(path: tuple) -> str:
    """encoder/layer3/... (or the stacked encoder/layers/...) → 'encoder/self_attn_layers';
    decoder/level2_block1/... (or the stacked decoder/level2_blocks/...) → 'decoder/level2'."""
    keys = [getattr(k, "key", str(k)) for k in path]
    top, sub = keys[0], keys[1]
    if len(keys) == 2:  # a leaf directly under encoder/decoder (embed, head, latents)
        return f"{top}/{sub}"
    match = re.match(r"(level\d+)_block(\d+|s)$", sub)
    if match:
        return f"{top}/{match.group(1)}"
    return f"{top}/self_attn_layers" if re.match(r"layer(\d+|s)$", sub) else f"{top}/{sub}"


def parameter_summary(cfg: ModelConfig) -> dict:
    """{'groups': {name: count}, 'encoder_params', 'decoder_params', 'total_params', 'param_bytes'}."""
    shapes = param_shapes(cfg)
    groups: dict[str, int] = collections.OrderedDict()
    total_bytes = 0
    for path, leaf in jax.tree_util.tree_flatten_with_path(shapes)[0]:
        name = _group_name(path)
        groups[name] = groups.get(name, 0) + math.prod(leaf.shape)
        total_bytes += math.prod(leaf.shape) * leaf.dtype.itemsize
    encoder = sum(n for k, n in groups.items() if k.startswith("encoder/"))
    decoder = sum(n for k, n in groups.items() if k.startswith("decoder/"))
    return {
        "groups": dict(groups),
        "encoder_params": encoder,
        "decoder_params": decoder,
        "total_params": encoder + decoder,
        "param_bytes": total_bytes,
        "decoder_blocks": sum(cfg.levels),
        "levels": list(cfg.levels),
        "shortening": list(cfg.shortening),
        "width": cfg.width,
        "encoder_width": cfg.encoder.width,
        "encoder_layers": cfg.encoder.num_layers + 1,
        "num_latents": cfg.encoder.num_latents,
    }


def param_sharding_table(cfg: ModelConfig, mesh_shape: dict[str, int]) -> dict[str, dict]:
    """``{param path: {"shape", "logical", "spec", "shard_shape"}}`` on a mesh of ``mesh_shape``.

    Mesh axes of size 1 still appear in ``spec`` (the mapping is the rules table's, not the
    device count's); ``shard_shape`` is the per-device block. Raises ConfigError when a sharded
    dimension is not divisible by its mesh axes (a partitioning XLA would have to pad).
    """
    shapes = dict(
        (jax.tree_util.keystr(k), leaf)
        for k, leaf in jax.tree_util.tree_flatten_with_path(param_shapes(cfg))[0]
    )
    logical = jax.tree_util.tree_flatten_with_path(
        param_logical_axes(cfg), is_leaf=lambda x: isinstance(x, jax.sharding.PartitionSpec)
    )[0]
    table = {}
    for key, spec in logical:
        name = jax.tree_util.keystr(key)
        shape = tuple(shapes[name].shape)
        mesh_spec = tuple(logical_to_mesh_spec(spec))
        shard = []
        for dim, entry in zip(shape, mesh_spec + (None,) * (len(shape) - len(mesh_spec))):
            axes = () if entry is None else (entry,) if isinstance(entry, str) else tuple(entry)
            split = math.prod(mesh_shape[a] for a in axes)
            if dim % split:
                raise ConfigError(f"{name}: dimension {dim} is not divisible by mesh axes {axes} ({split})")
            shard.append(dim // split)
        table[name] = {
            "shape": list(shape),
            "logical": list(spec),
            "spec": [list(e) if isinstance(e, tuple) else e for e in mesh_spec],
            "shard_shape": shard,
        }
    return table


def format_table(summary: dict, cfg: ModelConfig) -> str:
    def depth_note(name: str) -> str:
        if name == "encoder/self_attn_layers":
            return f"{cfg.encoder.num_layers} blocks"
        if name == "encoder/cross":
            return f"{cfg.encoder.num_latents} {cfg.encoder.query_sampling} queries -> points"
        match = re.match(r"decoder/level(\d+)$", name)
        if not match:
            return ""
        i = int(match.group(1))
        depth = min(i, len(cfg.levels) - 1 - i)
        factor = math.prod(cfg.shortening[:depth])
        return f"{cfg.levels[i]} blocks @ 1/{factor}"

    rows = [("module", "params", "note")]
    for name, count in summary["groups"].items():
        rows.append((name, f"{count:,}", depth_note(name)))
    rows.append(("encoder total", f"{summary['encoder_params']:,}", ""))
    rows.append(("decoder total", f"{summary['decoder_params']:,}", ""))
    rows.append(("total", f"{summary['total_params']:,}", f"{summary['param_bytes'] / 2**20:,.1f} MiB"))
    widths = [max(len(r[c]) for r in rows) for c in range(3)]
    lines = []
    for i, row in enumerate(rows):
        lines.append(f"{row[0]:<{widths[0]}}  {row[1]:>{widths[1]}}  {row[2]}".rstrip())
        if i == 0 or row[0] == "decoder/head" or (i + 1 < len(rows) and rows[i + 1][0] == "encoder total"):
            lines.append("-" * (sum(widths) + 4))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m sato_jax.model.summary",
        description="Per-module parameter counts of a config's model (jax.eval_shape: nothing is allocated).",
    )
    add_config_arguments(
        parser, config_help="YAML config file, e.g. configs/sato_0p5b.yaml", example="model.width=512"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument(
        "--sharding", action="store_true", help="print every parameter's shape and PartitionSpec instead"
    )
    parser.add_argument(
        "--devices", type=int, default=8, help="devices the mesh is resolved for with --sharding (default 8)"
    )
    parser.add_argument(
        "--write-sharding",
        metavar="FILE",
        default=None,
        help="write the sharding table as JSON to FILE (e.g. to rewrite tests/golden/stage1_tri_sharding_8dev.json)",
    )
    args = parser.parse_args(argv)
    sections = or_print_error(lambda: load_sections(args.config, args.overrides, SECTIONS))
    if sections is None:
        return 2
    model_cfg = sections["model"]
    problem = output_path_problem(args.write_sharding) if args.write_sharding else None
    if problem:
        print(f"error: --write-sharding {args.write_sharding}: {problem}", file=sys.stderr)
        return 2
    if args.sharding or args.write_sharding:
        try:
            mesh_shape = dict(zip(MESH_AXES, resolve_mesh_shape(sections["mesh"], args.devices)))
            table = param_sharding_table(model_cfg, mesh_shape)
        except ConfigError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        golden = {"config": args.config, "overrides": args.overrides, "devices": args.devices,
                  "mesh": mesh_shape, "params": table}  # fmt: skip
        if args.write_sharding:
            os.makedirs(os.path.dirname(os.path.abspath(args.write_sharding)), exist_ok=True)
            with open(args.write_sharding, "w") as f:
                json.dump(golden, f, indent=1, sort_keys=True)
                f.write("\n")
            print(f"wrote {len(table)} parameters' shardings to {args.write_sharding}")
        elif args.json:
            print(json.dumps(golden))
        else:
            width = max(len(k) for k in table)
            print(f"{args.config} on {args.devices} devices, mesh {mesh_shape}")
            for name, row in table.items():
                print(f"{name:<{width}}  {str(tuple(row['shape'])):<20} {str(tuple(row['spec'])):<28} "
                      f"per device {tuple(row['shard_shape'])}")  # fmt: skip
        return 0
    summary = parameter_summary(model_cfg)
    if args.json:
        print(json.dumps({"config": args.config, **summary}))
    else:
        print(
            f"{args.config}: levels {model_cfg.levels}, shortening {model_cfg.shortening}, width {model_cfg.width}"
        )
        print(format_table(summary, model_cfg))
    return 0


if __name__ == "__main__":
    sys.exit(main())
