"""``python -m sato_jax.plan --config CONFIG [--devices N] [--set K=V ...] [--json]``: the
per-device memory plan of the real sharded train step, compiled (never run) from abstract shapes.

It builds exactly what ``python -m sato_jax.train`` builds — the config's device mesh, the model's
logical-axis shardings, the optimizer, remat, the state-donating jitted step
(``training.train_step.jit_train_step``) — on N forced CPU devices, lowers and compiles it from
``jax.eval_shape`` / ShapeDtypeStructs only (no parameter is allocated or initialised; ``data.path``
and ``train.init_from`` are not touched), and prints per device:

* argument / output / alias / temporary bytes and the peak (``arguments + outputs + temporaries −
  aliased``; the state is donated, so its input and output share buffers), from XLA's
  ``memory_analysis()`` of the SPMD-partitioned (per-device) program;
* the largest temporary buffers with their shapes and the op that makes them, from XLA's buffer
  assignment (dumped with ``--xla_dump_to``; the CPU backend writes it — where a backend does not,
  the plan says so);
* how params and optimizer state are split: bytes per device, sharded and replicated leaves.

A top-level command-line module (it builds on the training package, so it sits above it in the
layering). It sets ``XLA_FLAGS`` before JAX is imported, so run it as its own process.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import sys
import tempfile

from sato_jax.config import ConfigError, load_config_for_cli
from sato_jax.config_files import add_config_arguments

_VALUE = re.compile(
    r"^\s*value: <\d+ (?P<name>[^ >]+) @\d+> \(size=(?P<size>\d+),offset=\d+\): (?P<shape>\S+)"
)
_ALLOCATION = re.compile(r"^allocation \d+: size \d+(?P<kind>.*)$")
_OP_NAME = re.compile(r"^\s*(?:ROOT )?%(?P<name>[^ ]+) = .*?op_name=\"(?P<op>[^\"]+)\"")
GIB = 2**30


def _bytes_per_device(abstract_tree) -> tuple[int, int, int]:
    """``(bytes on one device, sharded leaves, replicated leaves)`` of a tree of sharded ShapeDtypeStructs."""
    import jax
    import numpy as np

    total = sharded = replicated = 0
    for leaf in jax.tree.leaves(abstract_tree):
        shard = leaf.sharding.shard_shape(leaf.shape)
        total += int(np.prod(shard, dtype=np.int64)) * leaf.dtype.itemsize
        if tuple(shard) == tuple(leaf.shape):
            replicated += 1
        else:
            sharded += 1
    return total, sharded, replicated


def largest_temporaries(dump_dir: str, top: int) -> list[dict] | None:
    """The ``top`` largest values living in temporary allocations of the train step, from XLA's
    buffer-assignment dump: ``{"bytes", "shape", "instruction", "op"}`` each; None without a dump."""
    assignments = sorted(glob.glob(os.path.join(dump_dir, "*train_step*buffer-assignment.txt")))
    if not assignments:
        return None
    path = assignments[-1]
    hlo_path = path.replace("-buffer-assignment.txt", ".txt")
    op_names = {}
    if os.path.exists(hlo_path):
        with open(hlo_path) as f:
            for line in f:
                m = _OP_NAME.match(line)
                if m:
                    op_names[m["name"]] = m["op"]
    values, in_temp = {}, False
    with open(path) as f:
        for line in f:
            alloc = _ALLOCATION.match(line)
            if alloc:
                in_temp = "parameter" not in alloc["kind"] and "output" not in alloc["kind"]
                in_temp = in_temp and "constant" not in alloc["kind"] and "thread-local" not in alloc["kind"]
                continue
            m = _VALUE.match(line)
            if m and in_temp:
                name = m["name"]
                size = int(m["size"])
                if size > values.get(name, {}).get("bytes", -1):
                    values[name] = {"bytes": size, "shape": m["shape"], "instruction": name,
                                    "op": op_names.get(name, "")}  # fmt: skip
    return sorted(values.values(), key=lambda v: -v["bytes"])[:top]


def plan(cfg, top: int) -> dict:
    """Lower and compile the train step of ``cfg`` on this process's devices; the plan as a dict."""
    import jax
    import numpy as np

    from sato_jax.data.batch import batch_spec
    from sato_jax.training.device_mesh import build_device_mesh
    from sato_jax.training.loop import check_batch_layout, sato_model_parts
    from sato_jax.training.optimizer import make_lr_schedule, make_optimizer
    from sato_jax.training.sharding import abstract_sharded_state, batch_sharding
    from sato_jax.training.train_step import jit_train_step, make_init_state

    mesh = build_device_mesh(cfg.mesh)
    check_batch_layout(cfg, mesh)
    parts = sato_model_parts(cfg.model, mesh)
    optimizer = make_optimizer(cfg.train)
    batch, window, points = cfg.train.batch_size, cfg.data.window, cfg.data.num_points
    data_sharding = batch_sharding(mesh)
    spec = batch_spec(batch, window, points, pack=cfg.data.pack, pack_slots=cfg.data.pack_slots)
    abstract_batch = {
        key: jax.ShapeDtypeStruct(array.shape, array.dtype, sharding=data_sharding)
        for key, array in spec.items()
        if not array.host_only
    }
    with jax.set_mesh(mesh), parts.context():
        init_state_fn = make_init_state(parts.init, optimizer, window, points)
        abstract_state, shardings = abstract_sharded_state(
            init_state_fn, parts.param_shardings, optimizer, mesh, cfg.train.seed
        )
        step = jit_train_step(
            parts.apply, optimizer, make_lr_schedule(cfg.train), cfg.train.grad_accum, mesh, shardings
        )
        compiled = step.lower(abstract_state, abstract_batch).compile()
    mem = compiled.memory_analysis()
    out = {
        "name": "train_step_plan",
        "config": cfg.name,
        "devices": mesh.size,
        "mesh": dict(mesh.shape),
        "backend": jax.default_backend(),
        "global_batch": batch,
        "per_device_batch": batch // max(1, mesh.shape["data"] * mesh.shape["fsdp"]),
        "grad_accum": cfg.train.grad_accum,
        "window": window,
        "num_points": points,
        "pack_slots": cfg.data.pack_slots if cfg.data.pack else None,
        "remat": cfg.model.remat,
        "attention_impl": cfg.model.attention_impl,
        "compute_dtype": cfg.model.compute_dtype,
    }
    if mem is None:
        out["memory_reason"] = f"the {jax.default_backend()} backend gives no memory analysis"
    else:
        fields = {
            "argument": mem.argument_size_in_bytes,
            "output": mem.output_size_in_bytes,
            "alias": mem.alias_size_in_bytes,
            "temp": mem.temp_size_in_bytes,
        }
        for key, value in fields.items():
            out[f"{key}_gib_per_device"] = round(int(value) / GIB, 3)
        peak = fields["argument"] + fields["output"] + fields["temp"] - fields["alias"]
        out["peak_gib_per_device"] = round(int(peak) / GIB, 3)
    params_bytes, params_sharded, params_replicated = _bytes_per_device(abstract_state["params"])
    opt_bytes, opt_sharded, opt_replicated = _bytes_per_device(abstract_state["opt_state"])
    out["params"] = int(sum(int(np.prod(x.shape)) for x in jax.tree.leaves(abstract_state["params"])))
    out["params_gib_per_device"] = round(params_bytes / GIB, 3)
    out["params_leaves_sharded"], out["params_leaves_replicated"] = params_sharded, params_replicated
    out["opt_state_gib_per_device"] = round(opt_bytes / GIB, 3)
    out["opt_state_leaves_sharded"], out["opt_state_leaves_replicated"] = opt_sharded, opt_replicated
    return out


def format_plan(out: dict) -> str:
    lines = [
        f"train step of {out['config']} on {out['devices']} {out['backend']} devices, mesh {out['mesh']}; "
        f"global batch {out['global_batch']} (per device {out['per_device_batch']}, grad_accum "
        f"{out['grad_accum']}) x {out['window']} tokens, {out['num_points']:,} points; remat "
        f"{out['remat']}, attention {out['attention_impl']}, {out['compute_dtype']}",
        f"params {out['params']:,}: {out['params_gib_per_device']} GiB per device "
        f"({out['params_leaves_sharded']} leaves sharded, {out['params_leaves_replicated']} replicated); "
        f"optimizer state {out['opt_state_gib_per_device']} GiB per device "
        f"({out['opt_state_leaves_sharded']} sharded, {out['opt_state_leaves_replicated']} replicated)",
    ]
    if "peak_gib_per_device" in out:
        lines.append(
            "per device: arguments {argument_gib_per_device} GiB, outputs {output_gib_per_device} GiB, "
            "aliased {alias_gib_per_device} GiB, temporaries {temp_gib_per_device} GiB, "
            "peak {peak_gib_per_device} GiB".format(**out)
        )
    else:
        lines.append(out["memory_reason"])
    if out.get("largest_temporaries") is None:
        lines.append(out.get("largest_temporaries_reason", ""))
    else:
        lines.append("largest temporary buffers (per device):")
        for t in out["largest_temporaries"]:
            lines.append(f"  {t['bytes'] / GIB:8.3f} GiB  {t['shape']:<32} {t['instruction']:<28} {t['op']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sato_jax.plan",
        description="Per-device memory plan of the real sharded train step, compiled (never run) on N forced "
        "CPU devices from abstract shapes.",
        epilog="Exit status: 0 planned, 2 bad config or arguments (e.g. a mesh that does not fit N devices).",
    )
    add_config_arguments(parser, config_help="YAML config file, e.g. configs/stage1_tri.yaml")
    parser.add_argument(
        "--devices",
        type=int,
        default=None,
        help="forced CPU devices to plan for (default: the product of the config's mesh axes, -1 counted as 1)",
    )
    parser.add_argument("--top", type=int, default=12, help="how many of the largest temporaries to list")
    parser.add_argument("--json", action="store_true", help="print ONE line: a JSON object")
    args = parser.parse_args(argv)
    cfg = load_config_for_cli(args)
    if cfg is None:
        return 2
    devices = args.devices
    if devices is None:
        devices = max(1, cfg.mesh.data) * max(1, cfg.mesh.fsdp) * max(1, cfg.mesh.tensor)
    if devices < 1:
        parser.error("--devices must be >= 1")
    dump_dir = tempfile.mkdtemp(prefix="sato_plan_")
    os.environ["JAX_PLATFORMS"] = "cpu"
    os.environ["XLA_FLAGS"] = " ".join([
        os.environ.get("XLA_FLAGS", ""), f"--xla_force_host_platform_device_count={devices}",
        f"--xla_dump_to={dump_dir}", "--xla_dump_hlo_module_re=.*train_step.*", "--xla_dump_hlo_pass_re=^$",
    ])  # fmt: skip
    import jax  # the backend starts here and reads XLA_FLAGS (importing jax does not start it)

    # A persistent-cache hit would skip the compiler and with it the buffer-assignment dump (and
    # the compile time would be a cache read): the plan always compiles.
    jax.config.update("jax_enable_compilation_cache", False)
    if jax.device_count() != devices or jax.default_backend() != "cpu":
        print(f"error: found {jax.device_count()} {jax.default_backend()} devices, not {devices} CPU devices: "
              "JAX's backend was started before the plan set XLA_FLAGS (run the plan as its own process)",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        out = plan(cfg, args.top)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    temporaries = largest_temporaries(dump_dir, args.top)
    out["largest_temporaries"] = temporaries
    if temporaries is None:
        out["largest_temporaries_reason"] = "this backend wrote no buffer assignment"
    print(json.dumps(out, allow_nan=False) if args.json else format_plan(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
