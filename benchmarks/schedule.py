"""The paper's three-stage schedule (200K + 80K + 25K steps) as days on TPU slices: a compute bound.

    python -m benchmarks.schedule [--slices v5p-64 v5p-128 v5e-256] [--mfu 1.0 0.5]

For each stage config (``configs/stage1_tri.yaml``, ``stage2_uv.yaml``, ``stage3_quad.yaml``: their
steps, global batch, windows and points) and each slice, the training time if every chip ran the
step's model FLOPs (``sato_jax.model.flops.model_flops_per_step``: 3 × forward, no remat recompute)
at its bf16 peak (``sato_jax.training.device_peaks``), and at each ``--mfu`` given. Nothing is
compiled or run: this is a lower bound on the compute alone (no memory traffic, no remat recompute,
no input pipeline, no communication, no restarts), not a measurement; the compile plan
(``python -m sato_jax.plan --topology ...``) gives the roofline MFU ceiling of one step.

Prints one JSON line per (stage, slice, mfu): ``{"name": "schedule_stage", "stage", "slice",
"chips", "steps", "global_batch", "model_flops_per_step", "mfu", "seconds_per_step", "days"}``,
then per (slice, mfu) ``{"name": "schedule_total", "days", ...}``.
"""

from __future__ import annotations

import argparse
import os
import sys

from benchmarks.jsonl import emit
from sato_jax.cli_help import DefaultsHelpFormatter

STAGES = ("stage1_tri", "stage2_uv", "stage3_quad")
# Slice name → (device_kind the peak table matches, chips).
SLICES = {"v5p-64": ("TPU v5p", 64), "v5p-128": ("TPU v5p", 128), "v5e-256": ("TPU v5 lite", 256)}
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.schedule",
        description="Days of the paper's three training stages on TPU slices, from model FLOPs and the "
        "bf16 peak table (a compute lower bound, nothing is run).",
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("--slices", nargs="+", default=list(SLICES), choices=list(SLICES), help="TPU slices")
    p.add_argument(
        "--mfu", nargs="+", type=float, default=[1.0, 0.5], help="model FLOPs utilisations to assume"
    )
    return p


def stage_days(cfg, device_kind: str, chips: int, mfu: float) -> dict:
    """One stage's steps on ``chips`` chips of ``device_kind`` at ``mfu``: seconds per step and days."""
    from sato_jax.model.flops import model_flops_per_step
    from sato_jax.training.device_peaks import device_peak

    peak = device_peak(device_kind)
    flops = model_flops_per_step(cfg, cfg.train.batch_size)
    seconds = flops / (chips * peak.bf16_flops_per_s * mfu)
    return {
        "steps": cfg.train.steps,
        "global_batch": cfg.train.batch_size,
        "model_flops_per_step": flops,
        "peak_bf16_flops_per_s_per_chip": peak.bf16_flops_per_s,
        "seconds_per_step": seconds,
        "days": seconds * cfg.train.steps / 86400,
    }


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not all(0 < m <= 1 for m in args.mfu):
        print(f"error: --mfu values must be in (0, 1], got {args.mfu}", file=sys.stderr)
        return 2
    from sato_jax.config import load_config

    configs = {name: load_config(os.path.join(ROOT, "configs", f"{name}.yaml")) for name in STAGES}
    for slice_name in args.slices:
        kind, chips = SLICES[slice_name]
        for mfu in args.mfu:
            total = 0.0
            for name, cfg in configs.items():
                row = stage_days(cfg, kind, chips, mfu)
                total += row["days"]
                emit(name="schedule_stage", stage=name, slice=slice_name, chips=chips, mfu=mfu, **row)
            emit(name="schedule_total", slice=slice_name, chips=chips, mfu=mfu, days=total,
                 bound="compute only: model FLOPs at the given MFU of the bf16 peak")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
