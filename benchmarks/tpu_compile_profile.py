"""Where the TPU compiler spends a plan's compile time, from libtpu's own log.

    python -m benchmarks.tpu_compile_profile --config configs/stage1_tri_v5e.yaml --topology v5e:4x4 \
        [--set KEY=VALUE ...] [--program train] [--top 15] [--log FILE | --save-log FILE]

Runs ``python -m sato_jax.plan`` once in a subprocess with libtpu's verbose log switched on
(``TPU_VMODULE=lowering_emitter=2,hlo_pass_pipeline=1``, ``TPU_STDERR_LOG_LEVEL=0``: the variables
must be set before libtpu loads, hence the subprocess), then reads the log: the compiler's stage
durations (``HLO_PASSES``, ``BACKEND_PASSES``, ``CODE_GENERATION``, ``END_TO_END``), and the time each
fusion spent being lowered ("Started lowering X" … "Finished lowering X", per compiler thread),
summed by what the fusion computes (its ``op_name`` metadata: the model's named scopes). The sums
are CPU seconds over the compiler's threads (two on a 2-core host), not wall time. Each fusion's
emitted code size too ("SEQUENTIAL_TRY_END ... status=OK ... overlay_bundles=N": the bundles of TPU
instructions its lowering produced), which its lowering time follows (docs/tpu.md), and whether it
is an async collective fusion (a matmul fused with the FSDP all-gather / reduce-scatter it overlaps).
``--log FILE`` reads a log written before instead of compiling; ``--save-log FILE`` keeps the log.

Prints JSON lines: ``{"name": "tpu_compile_stages", ...seconds per stage, "plan": the plan's own
line}``, ``{"name": "tpu_compile_fusions", "fusions", "lowering_cpu_s", "bundles",
"ms_per_kilobundle", "seconds_bundles_correlation", "async_collective": {"fusions",
"lowering_cpu_s", "bundles"}, "by_part": {...}, "by_part_bundles": {...}, "by_phase": {...},
"top": [[seconds, fusion, op_name, bundles], ...]}``.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import statistics
import subprocess
import sys

from benchmarks.jsonl import emit
from sato_jax.cli_help import DefaultsHelpFormatter

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LOG_ENV = {
    "TPU_STDERR_LOG_LEVEL": "0",
    "TPU_MIN_LOG_LEVEL": "0",
    "TPU_VMODULE": "lowering_emitter=2,hlo_pass_pipeline=1",
}
_LINE = re.compile(r"^I\d{4} (\d\d):(\d\d):(\d\d\.\d+)\s+(\d+) (\S+?\.cc):\d+\] (.*)$")
_STAGE = re.compile(r"(HLO_PASSES|BACKEND_PASSES|CODE_GENERATION|END_TO_END) stage duration: (.*)$")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_TRY_END = re.compile(r"SEQUENTIAL_TRY_END: hlo=(\S+) .*status=OK .*overlay_bundles=(\d+)")
_CALLS = re.compile(r"for %(\S+) = .*?calls=%([A-Za-z_]+)")
# What a fusion computes, by the first of these its op_name holds (the model's named scopes).
PARTS = (
    ("splash", "splash"),
    ("self-attention projections", "project_qkv"),
    ("self-attention output", "self_attn.project_out"),
    ("cross-attention", "cross_attn"),
    ("decoder MLP", "mlp_block"),
    ("encoder cross block", "/cross/"),
    ("encoder layers", "encoder"),
    ("shorten / upsample", "shorten"),
    ("shorten / upsample", "upsample"),
    ("logits and loss", "logits"),
    ("logits and loss", "loss"),
    ("embedding", "embed"),
    ("optimizer (AdamW, NaN guard)", "optimizer_update"),
    ("optimizer (AdamW, NaN guard)", "jit(_where)/select_n"),  # the guard's select before 2026-12-24
    ("gradient norm", "grad_norm"),
    ("micro-batch gradient sum", "grad_accumulate"),
)


def duration_seconds(text: str) -> float:
    """libtpu's durations ("3m4.03652119075s", "14.74603169725s", "9 us") → seconds."""
    minutes = re.match(r"^(\d+)m(.*)$", text.strip())
    if minutes:
        return 60 * int(minutes.group(1)) + duration_seconds(minutes.group(2))
    value, unit = re.match(r"^([\d.]+)\s*(us|ms|s)$", text.strip()).groups()
    return float(value) * {"us": 1e-6, "ms": 1e-3, "s": 1.0}[unit]


def part_of(op_name: str, fusion: str) -> str:
    for part, key in PARTS:
        if key in op_name or key in fusion:
            return part
    return "other" if op_name else "unnamed"


def phase_of(op_name: str) -> str:
    """forward, the remat recompute inside the backward pass, or the backward (transpose) itself."""
    if "rematted_computation" in op_name:
        return "remat recompute"
    return "backward" if "transpose(" in op_name else "forward"


def read_log(lines) -> dict:
    """Stage durations, per-fusion lowering seconds, emitted bundles and kind from libtpu's log lines."""
    stages, started, seconds, op_names = {}, {}, collections.Counter(), {}
    bundles, async_collective = {}, set()
    for line in lines:
        stage = _STAGE.search(line)
        if stage:
            stages[stage.group(1)] = duration_seconds(stage.group(2))
            continue
        match = _LINE.match(line)
        if not match or match.group(5) != "lowering_emitter.cc":
            continue
        hours, minutes, secs, thread = match.group(1), match.group(2), match.group(3), match.group(4)
        stamp, message = 3600 * int(hours) + 60 * int(minutes) + float(secs), match.group(6)
        tried = _TRY_END.search(message)
        if tried:  # a failed attempt (RESOURCE_EXHAUSTED) is retried; the OK one is what was emitted
            bundles[tried.group(1)] = int(tried.group(2))
            continue
        calls = _CALLS.search(message)
        if calls and calls.group(2) == "async_collective_fusion":
            async_collective.add(calls.group(1))
        if message.startswith("Started lowering "):
            started[(thread, message.split()[2])] = stamp
        elif message.startswith("Finished lowering "):
            key = (thread, message.split()[2])
            if key in started:
                seconds[key[1]] += stamp - started.pop(key)
        elif "reporting instr:%" in message:
            op = _OP_NAME.search(message)
            op_names[message.split("instr:%", 1)[1].split(" ", 1)[0]] = op.group(1) if op else ""
    return {
        "stages": stages,
        "seconds": seconds,
        "op_names": op_names,
        "bundles": bundles,
        "async_collective": async_collective,
    }


def _correlation(xs: list[float], ys: list[float]) -> float | None:
    """Pearson's r of two equally long lists (None for fewer than 3 pairs or no spread)."""
    if len(xs) < 3:
        return None
    try:
        return round(statistics.correlation(xs, ys), 3)
    except statistics.StatisticsError:  # a constant list
        return None


def summarise(log: dict, top: int) -> dict:
    by_part, by_phase, by_part_bundles = collections.Counter(), collections.Counter(), collections.Counter()
    async_fusions = async_seconds = async_bundles = 0
    for fusion, secs in log["seconds"].items():
        op = log["op_names"].get(fusion, "")
        by_part[part_of(op, fusion)] += secs
        by_part_bundles[part_of(op, fusion)] += log["bundles"].get(fusion, 0)
        by_phase[phase_of(op)] += secs
        if fusion in log["async_collective"]:
            async_fusions, async_seconds = async_fusions + 1, async_seconds + secs
            async_bundles += log["bundles"].get(fusion, 0)
    ranked = sorted(log["seconds"].items(), key=lambda item: -item[1])[:top]
    sized = [f for f in log["seconds"] if f in log["bundles"]]
    total_bundles = sum(log["bundles"][f] for f in sized)
    sized_seconds = sum(log["seconds"][f] for f in sized)
    return {
        "fusions": len(log["seconds"]),
        "lowering_cpu_s": round(sum(log["seconds"].values()), 2),
        # Code size: the fusions whose emitted bundles the log gives (all of them with libtpu 0.0.42).
        "bundles": total_bundles,
        "ms_per_kilobundle": round(1e6 * sized_seconds / total_bundles, 1) if total_bundles else None,
        "seconds_bundles_correlation": _correlation(
            [log["bundles"][f] for f in sized], [log["seconds"][f] for f in sized]
        ),
        "async_collective": {
            "fusions": async_fusions,
            "lowering_cpu_s": round(async_seconds, 2),
            "bundles": async_bundles,
        },
        "by_part": {k: round(v, 2) for k, v in by_part.most_common()},
        "by_part_bundles": dict(by_part_bundles.most_common()),
        "by_phase": {k: round(v, 2) for k, v in by_phase.most_common()},
        "top": [[round(s, 2), f, log["op_names"].get(f, ""), log["bundles"].get(f)] for f, s in ranked],
    }


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.tpu_compile_profile",
        description="Compile one plan for a TPU topology with libtpu's verbose log and say where the "
        "compile time goes (stage durations, per-fusion lowering time by model part).",
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("--config", default="configs/stage1_tri_v5e.yaml", help="config file")
    p.add_argument(
        "--topology", default="v5e:4x4", help="TPU topology (python -m sato_jax.plan --list-topologies)"
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="config override (repeatable)"
    )
    p.add_argument("--program", default="train", choices=("train", "prefill", "decode"), help="which program")
    p.add_argument("--top", type=int, default=15, help="how many of the slowest fusions to list")
    p.add_argument("--log", help="read this libtpu log (stderr of an earlier run) instead of compiling")
    p.add_argument("--save-log", metavar="FILE", help="also write the compile's libtpu log (its stderr) here")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    plan_line = None
    if args.log:
        with open(args.log, errors="replace") as f:
            log = read_log(f)
    else:
        cmd = [sys.executable, "-m", "sato_jax.plan", "--config", args.config, "--topology", args.topology,
               "--program", args.program, "--json"] + [a for kv in args.set for a in ("--set", kv)]  # fmt: skip
        proc = subprocess.run(cmd, cwd=ROOT, env={**os.environ, **LOG_ENV}, capture_output=True, text=True)
        if args.save_log:
            with open(args.save_log, "w") as f:
                f.write(proc.stderr)
        if proc.returncode != 0:
            tail = [
                line
                for line in proc.stdout.splitlines() + proc.stderr.splitlines()
                if "error" in line.lower()
            ]
            print(
                f"error: the plan failed (exit {proc.returncode}): {(tail or ['no error line'])[-1]}",
                file=sys.stderr,
            )
            return 2
        plan_line = json.loads(proc.stdout.strip().splitlines()[-1])
        log = read_log(proc.stderr.splitlines())
    if not log["stages"]:
        print(
            "error: no TPU compiler stage durations in the log (was libtpu's log level set?)", file=sys.stderr
        )
        return 2
    stages = {f"{k.lower()}_s": round(v, 2) for k, v in log["stages"].items()}
    emit({"name": "tpu_compile_stages", **stages, "plan": plan_line})
    emit({"name": "tpu_compile_fusions", **summarise(log, args.top)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
