"""Benchmark plumbing that the figures in docs/ rely on (the figures themselves are never asserted)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from benchmarks.train import DISTURBED_SPREAD, peak_summary

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_peak_summary_uses_the_median_and_flags_a_spread_over_15_percent():
    steady = peak_summary([100.0, 104.0, 98.0, 101.0])
    assert steady["peak_flops_per_s"] == 100.5 and not steady["disturbed"]
    noisy = peak_summary([100.0, 70.0, 101.0])
    assert noisy["peak_flops_per_s"] == 100.0 and noisy["peak_spread"] == pytest.approx(0.31)
    assert noisy["disturbed"] and DISTURBED_SPREAD == 0.15


@pytest.mark.slow
def test_train_benchmark_prints_strict_json_with_interleaved_peaks():
    cmd = [sys.executable, "-m", "benchmarks.train", "--configs", "tiny", "--devices", "1", "--steps", "3",
           "--batch", "2", "--window", "32", "--points", "32"]  # fmt: skip
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = [json.loads(line, parse_constant=lambda c: pytest.fail(f"bare {c} in JSON")) for line in
            proc.stdout.splitlines() if line.startswith("{")]  # fmt: skip
    (row,) = [r for r in rows if r["name"] == "train_step"]
    assert len(row["peak_readings"]) == row["timed_steps"] + 1 == 4
    assert row["step_time_min_s"] <= row["step_time_s"] <= row["step_time_max_s"]
    assert isinstance(row["disturbed"], bool) and 0 < row["mfu"] < 1


def test_train_benchmark_refuses_fewer_than_three_steps():
    proc = subprocess.run([sys.executable, "-m", "benchmarks.train", "--steps", "2"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2 and "--steps must be >= 3" in proc.stderr
