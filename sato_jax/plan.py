"""``python -m sato_jax.plan --config CONFIG [--devices N | --topology NAME] [--program
train|prefill|decode] [--set K=V ...] [--json]``: what the trainer's step (or the sampler's
prefill / one-token decode step) costs per device, compiled (never run) from abstract shapes.

It builds exactly what ``python -m sato_jax.train`` builds — the config's device mesh, the model's
logical-axis shardings, the optimizer, remat, the state-donating jitted step
(``training.train_step.jit_train_step``) — or the sampler's programs (``sato_jax.aot.programs``),
and compiles them for:

* ``--devices N`` (default): N forced CPU devices (XLA:CPU, a proxy: bf16 matmuls upcast, other
  fusions, blockwise attention);
* ``--topology NAME`` (``v5e:4x4``, ``v5p:2x2x2``, ``v4:2x2x1``, ``v6e:2x2`` …; ``--list-topologies``):
  the devices of that TPU slice, built by libtpu on this CPU host (requirements-tpu.txt), compiled
  by XLA:TPU — no TPU needed. ``attention_impl: auto`` is then compiled splash;
* ``--topology h100:8`` (``h100:HOSTSxGPUS``; ``a100:…`` likewise): NVIDIA H100s (A100s),
  compiled by XLA:GPU from a target description (the CUDA plugin of requirements-gpu-aot.txt, in an
  environment of its own) — no GPU needed; ``auto`` is then cuDNN's fused attention in bf16.
  XLA:GPU gives no cost analysis there.

Reported per device (one chip; v4: one TensorCore, as libtpu enumerates them): argument / output /
alias / temporary bytes, XLA's own peak figure (``peak_memory_in_bytes``) and the sum arguments +
outputs + temporaries − aliased (``peak_sum_gib_per_device``, what earlier plans called the peak); on a known
accelerator its HBM, bf16 peak and bandwidth (``training.device_peaks``), ``fits`` and headroom;
FLOPs and bytes accessed (XLA's ``cost_analysis``), the roofline bound ``max(FLOPs / peak, bytes /
bandwidth)`` and the HFU (compiled FLOPs) and MFU (``model.flops`` count) ceilings it implies; the
attention kernels in the compiled HLO; for decode the tokens/s bound; the compile time; the
largest temporaries where the compiler writes a buffer assignment (XLA:CPU does); how params and
optimizer state are split.

``--quick`` compiles with XLA's lowest execution-time optimisation effort
(``exec_time_optimization_effort=-1``): a first memory check in a fraction of the time (the stage-1
step on v5e:4x4: 23 – 27 s against 117 – 160 s), of a less-optimised program — its memory is not the
trainer's (docs/tpu.md), so no roofline is derived from it and the full compile decides.

A top-level command-line module (it builds on training and sampling). It sets ``XLA_FLAGS`` and
``JAX_PLATFORMS=cpu`` before JAX starts, so run it as its own process. Exit status: 0 planned, 2
bad config or arguments (a mesh that does not fit the devices, a topology libtpu does not build).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import shutil
import sys
import tempfile

from sato_jax.aot.topology import cuda_plugin_installed, quiet_fd2

if cuda_plugin_installed():
    # In a GPU-compile environment (requirements-gpu-aot.txt) the CUDA plugin writes its "no CUDA
    # driver" lines to fd 2 as JAX imports: keep them out of the plan's output, as libtpu's are
    # (an import error still raises, and its traceback prints once fd 2 is back).
    with quiet_fd2():
        import jax  # noqa: F401

from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.config import ConfigError, load_config_for_cli  # noqa: E402
from sato_jax.config_files import add_config_arguments  # noqa: E402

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


def largest_temporaries(dump_dir: str, top: int, module: str = "train_step") -> list[dict] | None:
    """The ``top`` largest values living in temporary allocations of the jit module named like
    ``module``, from XLA's buffer-assignment dump: ``{"bytes", "shape", "instruction", "op"}`` each;
    None without a dump."""
    assignments = sorted(glob.glob(os.path.join(dump_dir, f"*{module}*buffer-assignment.txt")))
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


PROGRAMS = ("train", "prefill", "decode")
# --quick: XLA's lowest execution-time effort. XLA:TPU then skips most of its optimisation (a one-chip
# MLP's gradient: 0.7 s instead of 6 - 9 s to compile, ~10x the estimated cycles; at -0.25 and
# above the program is unchanged: docs/tpu.md).
QUICK_COMPILER_OPTIONS = {"exec_time_optimization_effort": -1.0}
# jit module names of each program (the buffer-assignment dump is found by them)
_MODULE = {"train": "train_step", "prefill": "_begin", "decode": "decode_step"}


def _lower(cfg, mesh, args) -> list:
    from sato_jax.aot import programs

    if args.program == "train":
        return [programs.lower_train_step(cfg, mesh)]
    max_positions = args.max_positions or cfg.model.window
    if args.program == "prefill":
        return [programs.lower_prefill(cfg, mesh, args.batch, max_positions, args.prompt_len)]
    return programs.lower_decode_steps(cfg, mesh, args.batch, max_positions)


def _model_flops(cfg, args, devices: int) -> float | None:
    """Model FLOPs per device of one run of the program (``model.flops``); None for decode steps."""
    from sato_jax.model import flops

    if args.program == "train":
        return flops.model_flops_per_step(cfg, cfg.train.batch_size) / devices
    if args.program == "prefill":
        per_row = flops.forward_flops_per_example(cfg.model, args.prompt_len, cfg.data.num_points)
        return per_row * args.batch / devices
    return None


def compile_programs(cfg, args, devices=None) -> tuple:
    """``(mesh, [(Lowered, compiled, seconds), ...])``: ``args.program`` of ``cfg`` lowered on the
    config's mesh over ``devices`` (default: this process's) and compiled, each timed
    (``args.quick``: with :data:`QUICK_COMPILER_OPTIONS`)."""
    import time

    from sato_jax.training.device_mesh import build_device_mesh

    mesh = build_device_mesh(cfg.mesh, devices=devices)
    options = QUICK_COMPILER_OPTIONS if getattr(args, "quick", False) else None
    runs = []
    for item in _lower(cfg, mesh, args):
        start = time.perf_counter()
        compiled = item.lowered.compile(compiler_options=options)
        runs.append((item, compiled, time.perf_counter() - start))
    return mesh, runs


def plan(cfg, args, devices=None) -> dict:
    """Compile ``args.program`` of ``cfg`` (:func:`compile_programs`); the plan as a dict."""
    mesh, runs = compile_programs(cfg, args, devices)
    return report(cfg, args, mesh, runs)


def report(cfg, args, mesh, runs) -> dict:
    """The plan of compiled ``runs`` on ``mesh`` (``format_plan`` prints it, ``--json`` dumps it)."""
    import jax
    import numpy as np

    from sato_jax.aot import analysis
    from sato_jax.training.device_mesh import data_parallel_size
    from sato_jax.training.device_peaks import device_peak
    from sato_jax.training.throughput import step_counts_loop_bodies_once

    device = mesh.devices.flat[0]
    train = args.program == "train"
    batch = cfg.train.batch_size if train else args.batch
    out = {
        "name": f"{args.program}_plan",
        "program": args.program,
        "config": cfg.name,
        "devices": mesh.size,
        "topology": args.topology,
        "platform": device.platform,
        "device_kind": device.device_kind,
        "mesh": dict(mesh.shape),
        "backend": device.platform,
        "global_batch": batch,
        "per_device_batch": batch / data_parallel_size(mesh),
        "grad_accum": cfg.train.grad_accum if train else None,
        "window": cfg.data.window,
        "num_points": cfg.data.num_points,
        "pack_slots": cfg.data.pack_slots if cfg.data.pack and train else None,
        "remat": cfg.model.remat if train else "none",
        "attention_impl": cfg.model.attention_impl,
        "compute_dtype": cfg.model.compute_dtype,
        "programs": [item.name for item, _, _ in runs],
        "compile_s": round(sum(seconds for _, _, seconds in runs), 2),
        "compile_effort": "quick" if getattr(args, "quick", False) else "full",
    }
    if not train:
        out["max_positions"] = args.max_positions or cfg.model.window
        out["prompt_len"] = args.prompt_len if args.program == "prefill" else None
    kernels = sorted({k for _, compiled, _ in runs for k in analysis.attention_kernels(compiled.as_text())})
    out["attention_kernel"] = "+".join(kernels) or "none"
    memories = [analysis.memory_figures(compiled) for _, compiled, _ in runs]
    if any(m is None for m in memories):
        out["memory_reason"] = f"the {device.platform} compiler gives no memory analysis"
    else:
        mem = max(memories, key=lambda m: m["peak"])  # decode: the largest phase (phase 0 runs all depths)
        for key in ("argument", "output", "alias", "temp", "peak", "peak_sum"):
            out[f"{key}_gib_per_device"] = round(mem[key] / GIB, 3)
        out["peak_source"] = mem["peak_source"]
    costs = [analysis.cost_figures(compiled) for _, compiled, _ in runs]
    scale = 1.0 / len(costs)  # decode: the mean over a super-step's phases = per token
    has_costs = all(c["flops"] is not None for c in costs)
    out["flops_per_device"] = sum(c["flops"] for c in costs) * scale if has_costs else None
    out["bytes_accessed_per_device"] = sum(c["bytes_accessed"] for c in costs) * scale if has_costs else None
    if not has_costs:
        out["cost_reason"] = f"the {device.platform} compiler gives no cost analysis here: no roofline"
    # A roofline needs the byte count of the trainer's program: not there without a cost analysis,
    # and not that program's under --quick (a less-optimised compile).
    has_roofline = has_costs and out["compile_effort"] == "full"
    # Scanned layers or micro-batches: XLA's cost analysis holds each loop body once, so the compiled
    # FLOPs and bytes undercount the step (no HFU ceiling from them; the roofline's compute term
    # uses model FLOPs).
    out["compiled_counts_loop_bodies_once"] = train and step_counts_loop_bodies_once(cfg)
    model_flops = _model_flops(cfg, args, mesh.size)
    out["model_flops_per_device"] = model_flops
    out["model_flops_count"] = "sato_jax.model.flops (3x forward, no remat recompute)" if train else (
        "sato_jax.model.flops forward" if model_flops is not None else None)  # fmt: skip
    peak = device_peak(device.device_kind)
    out["step_time_bound_s"] = out["mfu_ceiling"] = out["hfu_ceiling"] = None
    out["hbm_gib_per_device"] = out["fits"] = None
    if peak is not None:
        # XLA's cost analysis counts no FLOPs inside Mosaic custom calls (splash attention): the
        # compute term takes the larger of the compiled and the model count, so MFU stays <= 1.
        work = max(out["flops_per_device"] or 0.0, model_flops or 0.0)
        bound = analysis.roofline(work, out["bytes_accessed_per_device"] or 0.0, peak)
        out["accelerator"] = peak.name
        out["accelerator_source"] = peak.source
        out["per_device_note"] = (
            f"figures per device as libtpu enumerates them: {peak.per_device_divisor} per {peak.name} chip "
            "(one per TensorCore), the chip's peaks divided accordingly"
            if peak.per_device_divisor > 1 else "one device per chip"
        )  # fmt: skip
        out["hbm_gib_per_device"] = round(bound["hbm_bytes_per_device"] / GIB, 3)
        out["bf16_tflops_per_device"] = bound["bf16_flops_per_s_per_device"] / 1e12
        out["hbm_gb_per_s_per_device"] = bound["hbm_bytes_per_s_per_device"] / 1e9
        if "peak_gib_per_device" in out:
            # the larger of XLA's peak and the sum: a plan should not call a program that may not fit "fits"
            need = max(out["peak_gib_per_device"], out["peak_sum_gib_per_device"])
            out["fits"] = need <= out["hbm_gib_per_device"]
            out["headroom_gib_per_device"] = round(out["hbm_gib_per_device"] - need, 3)
        out["step_time_bound_s"] = bound["step_time_bound_s"] if has_roofline else None
        out["bound_by"] = bound["bound_by"] if has_roofline else None
        if has_roofline and bound["step_time_bound_s"] > 0:
            if not out["compiled_counts_loop_bodies_once"]:  # else the compiled count is an undercount
                out["hfu_ceiling"] = (
                    out["flops_per_device"]
                    / bound["bf16_flops_per_s_per_device"]
                    / bound["step_time_bound_s"]
                )
            if model_flops is not None:
                rate = bound["bf16_flops_per_s_per_device"]
                out["mfu_ceiling"] = model_flops / rate / bound["step_time_bound_s"]
            if args.program == "decode":  # the bound is per token of every row (mean over the phases)
                out["tokens_per_s_bound_per_sequence"] = 1.0 / bound["step_time_bound_s"]
                out["tokens_per_s_bound_per_device"] = batch / bound["step_time_bound_s"] / mesh.size
    if train:
        state = runs[0][0].abstract_state
        params_bytes, params_sharded, params_replicated = _bytes_per_device(state["params"])
        opt_bytes, opt_sharded, opt_replicated = _bytes_per_device(state["opt_state"])
        out["params"] = int(sum(int(np.prod(x.shape)) for x in jax.tree.leaves(state["params"])))
        out["params_gib_per_device"] = round(params_bytes / GIB, 3)
        out["params_leaves_sharded"], out["params_leaves_replicated"] = params_sharded, params_replicated
        out["opt_state_gib_per_device"] = round(opt_bytes / GIB, 3)
        out["opt_state_leaves_sharded"], out["opt_state_leaves_replicated"] = opt_sharded, opt_replicated
    return out


def _g(value) -> str:
    return "n/a" if value is None else f"{value:.3g}"


def format_plan(out: dict) -> str:
    kind = "GPU target" if out["platform"] == "gpu" else "TPU topology"
    where = f"{kind} {out['topology']}: " if out.get("topology") else ""
    what = {"train": "train step", "prefill": "sampler prefill", "decode": "sampler decode step"}[
        out["program"]
    ]
    lines = [
        f"{what} of {out['config']} on {where}{out['devices']} {out['platform']} devices ({out['device_kind']}), "
        f"mesh {out['mesh']}; global batch {out['global_batch']} (per device {out['per_device_batch']:g}"
        + (f", grad_accum {out['grad_accum']}" if out["grad_accum"] else "")
        + f") x {out['window']} tokens, {out['num_points']:,} points; remat {out['remat']}, attention "
        f"{out['attention_impl']} (compiled: {out['attention_kernel']}), {out['compute_dtype']}; "
        f"compiled in {out['compile_s']} s ({len(out['programs'])} program(s)"
        + (", --quick" if out["compile_effort"] == "quick" else "")
        + ")",
    ]
    if out["program"] != "train":
        lines.append(f"static cache for {out['max_positions']} positions" + (
            f", prompt {out['prompt_len']} token(s)" if out["prompt_len"] else
            ", one program per phase of a super-step (figures: mean per token; memory: the largest phase)"))  # fmt: skip
    if "params" in out:
        lines.append(
            f"params {out['params']:,}: {out['params_gib_per_device']} GiB per device "
            f"({out['params_leaves_sharded']} leaves sharded, {out['params_leaves_replicated']} replicated); "
            f"optimizer state {out['opt_state_gib_per_device']} GiB per device "
            f"({out['opt_state_leaves_sharded']} sharded, {out['opt_state_leaves_replicated']} replicated)"
        )
    if "peak_gib_per_device" in out:
        lines.append(
            "per device: arguments {argument_gib_per_device} GiB, outputs {output_gib_per_device} GiB, "
            "aliased {alias_gib_per_device} GiB, temporaries {temp_gib_per_device} GiB, "
            "peak {peak_gib_per_device} GiB ({peak_source}; the sum arguments + outputs + temporaries - aliased "
            "is {peak_sum_gib_per_device} GiB)".format(**out)
        )
    else:
        lines.append(out["memory_reason"])
    if out.get("accelerator"):
        lines.append(
            f"{out['accelerator']} ({out['per_device_note']}): HBM {out['hbm_gib_per_device']} GiB per device, "
            f"fits: {out['fits']} (headroom {out.get('headroom_gib_per_device', 'n/a')} GiB); "
            f"bf16 {out['bf16_tflops_per_device']:.0f} TFLOP/s, {out['hbm_gb_per_s_per_device']:.0f} GB/s per device"
        )
    lines.append(
        f"per device per run: {_g(out['flops_per_device'])} FLOPs, {_g(out['bytes_accessed_per_device'])} bytes "
        f"accessed (XLA cost analysis); model FLOPs {_g(out['model_flops_per_device'])}"
    )
    if out["step_time_bound_s"] is not None:
        lines.append(
            f"roofline lower bound {out['step_time_bound_s'] * 1e3:.3g} ms ({out['bound_by']}-bound); "
            f"ceilings: HFU {_g(out['hfu_ceiling'])}, MFU {_g(out['mfu_ceiling'])}"
            + (
                f"; decode bound {out['tokens_per_s_bound_per_sequence']:.4g} tokens/s per sequence, "
                f"{out['tokens_per_s_bound_per_device']:.4g} per device at batch {out['global_batch']}"
                if "tokens_per_s_bound_per_sequence" in out
                else ""
            )  # fmt: skip
        )
    elif out.get("cost_reason"):
        lines.append(out["cost_reason"])
    elif out["compile_effort"] == "quick":
        lines.append(
            "--quick: compiled at XLA's lowest optimisation effort, a less-optimised program than the "
            "trainer's: its memory is a first check (the full compile decides), no roofline"
        )
    else:
        lines.append(f"no peak figures for {out['device_kind']} (training/device_peaks.py): no roofline")
    if out.get("largest_temporaries") is None:
        lines.append(out.get("largest_temporaries_reason", ""))
    else:
        lines.append("largest temporary buffers (per device):")
        for t in out["largest_temporaries"]:
            lines.append(f"  {t['bytes'] / GIB:8.3f} GiB  {t['shape']:<32} {t['instruction']:<28} {t['op']}")
    return "\n".join(lines)


def _list_topologies() -> int:
    from sato_jax.aot.topology import GPU_TARGETS, TopologyError, buildable_topologies

    try:
        rows = buildable_topologies()
    except TopologyError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for name, count, kind in rows:
        note = " (one device per TensorCore)" if kind == "TPU v4" else ""
        if ":" in name and name.partition(":")[0] in GPU_TARGETS:
            note = f" (CUDA plugin; any {name.partition(':')[0]}:GPUS or :HOSTSxGPUS)"
        print(f"{name:<12} {count:>4} devices  {kind}{note}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m sato_jax.plan",
        description="Per-device memory, cost and roofline of the real sharded train step (or the sampler's "
        "prefill / decode step), compiled (never run) from abstract shapes for N forced CPU devices or a TPU "
        "topology (libtpu's compiler on this host, no TPU needed).",
        epilog="Exit status: 0 planned, 2 bad config or arguments (e.g. a mesh that does not fit the devices), "
        "3 the compiler refused the program for want of device memory (with --json: one line, fits false).",
    )
    add_config_arguments(parser, config_help="YAML config file, e.g. configs/stage1_tri.yaml", required=False)
    target = parser.add_mutually_exclusive_group()
    target.add_argument(
        "--devices",
        type=int,
        default=None,
        help="forced CPU devices to plan for (default: the product of the config's mesh axes, -1 counted as 1)",
    )
    target.add_argument(
        "--topology",
        default=None,
        help="compile for this TPU topology, e.g. v5e:4x4, or GPU target, e.g. h100:8 (one host of 8 H100s; a100:8x8: 8 hosts of 8 A100s; "
        "needs requirements-gpu-aot.txt), on this host (see --list-topologies)",
    )
    target.add_argument(
        "--list-topologies",
        action="store_true",
        help="print the TPU topology names libtpu builds here (and the GPU targets, with the CUDA plugin)",
    )
    parser.add_argument(
        "--program",
        choices=PROGRAMS,
        default="train",
        help="train (the train step), prefill (the sampler's first program), decode (its one-token steps)",
    )
    parser.add_argument(
        "--batch", type=int, default=None, help="prefill / decode: rows sampled together (default 1)"
    )
    parser.add_argument(
        "--max-positions",
        type=int,
        default=None,
        help="prefill / decode: tokens the static cache holds (default: model.window)",
    )
    parser.add_argument(
        "--prompt-len", type=int, default=None, help="prefill: prompt tokens (default 1: BOS)"
    )
    parser.add_argument(
        "--top",
        type=int,
        default=12,
        help="how many of the largest temporaries to list, from XLA's buffer-assignment dump (written to a "
        "temporary folder, removed after); 0: no dump, so compile_s is the compile alone, as the trainer pays it",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="compile at XLA's lowest optimisation effort: a first memory check in a fraction of the time "
        "(stage 1 on v5e:4x4: ~25 s against ~2 min), of a less-optimised program than the trainer's (its memory differs, "
        "no roofline); the full compile decides",
    )
    parser.add_argument("--json", action="store_true", help="print ONE line: a JSON object")
    args = parser.parse_args(argv)
    os.environ["JAX_PLATFORMS"] = "cpu"  # the host's backend; a topology's devices come from libtpu
    if args.list_topologies:
        return _list_topologies()
    if args.config is None:
        parser.error("--config is required (except with --list-topologies)")
    cfg = load_config_for_cli(args)
    if cfg is None:
        return 2
    devices = args.devices
    if args.topology is None:
        if devices is None:
            devices = max(1, cfg.mesh.data) * max(1, cfg.mesh.fsdp) * max(1, cfg.mesh.tensor)
        if devices < 1:
            parser.error("--devices must be >= 1")
    if args.top < 0:
        parser.error("--top must be >= 0")
    # Flags a program does not read are refused, not ignored (the train step's batch is the config's).
    unread = {"train": ("batch", "max_positions", "prompt_len"), "decode": ("prompt_len",)}
    given = [name for name in unread.get(args.program, ()) if getattr(args, name) is not None]
    if given:
        flags = ", ".join("--" + name.replace("_", "-") for name in given)
        hint = " (its batch is train.batch_size: --set train.batch_size=N)" if args.program == "train" else ""
        parser.error(f"{flags}: not read by --program {args.program}{hint}")
    args.batch = 1 if args.batch is None else args.batch
    args.prompt_len = 1 if args.prompt_len is None else args.prompt_len
    # The buffer-assignment dump (for --top) is written while the program compiles: ~46 MB of HLO
    # text for the paper-scale step, inside compile_s (docs/tpu.md). --top 0 writes none.
    dump_dir = tempfile.mkdtemp(prefix="sato_plan_") if args.top > 0 else None
    try:
        return _plan_main(args, cfg, devices, dump_dir)
    finally:
        if dump_dir is not None:
            shutil.rmtree(dump_dir, ignore_errors=True)


def _plan_main(args, cfg, devices: int | None, dump_dir: str | None) -> int:
    """The rest of :func:`main` once the arguments are read: set XLA's flags, start JAX, plan, print."""
    flags = []
    if dump_dir is not None:
        flags += [f"--xla_dump_to={dump_dir}", f"--xla_dump_hlo_module_re=.*{_MODULE[args.program]}.*",
                  "--xla_dump_hlo_pass_re=^$"]  # fmt: skip
    if args.topology is None:
        flags.append(f"--xla_force_host_platform_device_count={devices}")
    os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", ""), *flags])
    import jax  # the backend starts here and reads XLA_FLAGS (importing jax does not start it)

    # A persistent-cache hit would skip the compiler and with it the buffer-assignment dump (and
    # the compile time would be a cache read): the plan always compiles.
    jax.config.update("jax_enable_compilation_cache", False)
    target_devices = None
    if args.topology is None:
        if jax.device_count() != devices or jax.default_backend() != "cpu":
            print(f"error: found {jax.device_count()} {jax.default_backend()} devices, not {devices} CPU devices: "
                  "JAX's backend was started before the plan set XLA_FLAGS (run the plan as its own process)",
                  file=sys.stderr)  # fmt: skip
            return 2
    else:
        from sato_jax.aot.topology import TopologyError, topology_devices

        try:
            target_devices = topology_devices(args.topology)
        except TopologyError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
    try:
        out = plan(cfg, args, target_devices)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except jax.errors.JaxRuntimeError as err:
        # XLA:TPU refuses a program that needs more than the chip's HBM: that is the plan's answer
        # ("does not fit"), not a crash; anything else the compiler raises stays a traceback.
        message = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        if "RESOURCE_EXHAUSTED" not in message:
            raise
        target = f"topology {args.topology}" if args.topology else f"{devices} CPU devices"
        if args.json:
            print(json.dumps({"name": f"{args.program}_plan", "program": args.program, "config": cfg.name,
                              "topology": args.topology,
                              "global_batch": cfg.train.batch_size if args.program == "train" else args.batch,
                              "fits": False, "error": message}))  # fmt: skip
        else:
            print(f"error: the {args.program} program does not fit {target}: {message}", file=sys.stderr)
        return 3
    except RuntimeError as err:
        # attention auto on a GPU mesh in bf16 is cuDNN's fused kernel, whose lowering reads the
        # cuDNN library's version: without the library, say what to install (or which kernel to take)
        if "cuDNN" not in str(err):
            raise
        print(f"error: {str(err).strip().splitlines()[0]} — cuDNN attention (attention_impl auto on a GPU mesh) "
              "needs the cuDNN library: pip install -r requirements-gpu-aot.txt, or --set "
              "model.attention_impl=blockwise", file=sys.stderr)  # fmt: skip
        return 2
    temporaries = None if dump_dir is None else largest_temporaries(dump_dir, args.top, _MODULE[args.program])
    out["largest_temporaries"] = temporaries
    out["compile_s_includes_dump"] = dump_dir is not None
    if dump_dir is None:
        out["largest_temporaries_reason"] = "--top 0: no buffer-assignment dump, no temporaries listed"
    elif temporaries is None:
        out["largest_temporaries_reason"] = (
            f"the {out['platform']} compiler wrote no buffer assignment to list temporaries from"
        )
    print(json.dumps(out, allow_nan=False) if args.json else format_plan(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
