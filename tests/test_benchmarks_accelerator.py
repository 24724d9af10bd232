"""benchmarks.accelerator: the peak table, and its CPU fallback (tiny config) end to end in a subprocess."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from benchmarks.accelerator import peak_for

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_peak_table_knows_the_usual_cards_and_names_why_not():
    assert peak_for("gpu", "NVIDIA H100 80GB HBM3")["peak_bf16_flops_per_s"] == 989e12
    assert peak_for("gpu", "NVIDIA H100 PCIe")["peak_bf16_flops_per_s"] == 756e12
    assert peak_for("gpu", "NVIDIA H200")["peak_bf16_flops_per_s"] == 989e12
    assert peak_for("gpu", "NVIDIA A100-SXM4-80GB")["peak_bf16_flops_per_s"] == 312e12
    assert peak_for("tpu", "TPU v5 lite")["peak_bf16_flops_per_s"] == 197e12
    assert peak_for("tpu", "TPU v5p")["peak_bf16_flops_per_s"] == 459e12
    assert peak_for("tpu", "TPU v4")["peak_bf16_flops_per_s"] == 275e12
    unknown = peak_for("gpu", "Some Future GPU")
    assert unknown["peak_bf16_flops_per_s"] is None and "Some Future GPU" in unknown["peak_reason"]
    assert peak_for("cpu", "cpu")["peak_bf16_flops_per_s"] is None


@pytest.mark.slow
def test_accelerator_benchmark_falls_back_to_tiny_on_cpu_with_strict_json():
    cmd = [sys.executable, "-m", "benchmarks.accelerator"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = [
        json.loads(line, parse_constant=lambda c: pytest.fail(f"bare {c} in JSON"))
        for line in proc.stdout.splitlines()
        if line.startswith("{")
    ]
    by_name = {r["name"]: r for r in rows}
    assert by_name["accelerator"]["tiny"] and by_name["accelerator"]["backend"] == "cpu"
    step = by_name["accelerator_train_step"]
    assert step["config"] == "tiny" and step["step_time_s"] > 0 and step["tokens_per_s"] > 0
    assert step["mfu"] is None and step["mfu_reason"]
    assert set(step["memory"]) >= {"bytes_in_use", "peak_bytes_in_use"}
    sample = by_name["accelerator_sampler"]
    # tokens: counted from the sampler's output (the tiny fallback asks for 32, every step run).
    assert sample["tokens"] == 32 and sample["tokens_per_s"] > 0
    assert step["step_time_min_s"] <= step["step_time_s"] <= step["step_time_max_s"]
    assert sample["seconds_min"] <= sample["seconds_median"] <= sample["seconds_max"]
