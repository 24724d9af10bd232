"""Benchmark plumbing that the figures in docs/ rely on (the figures themselves are never asserted)."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys

import pytest

from benchmarks import timing
from benchmarks.train import peak_summary

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _refuse(constant: str):
    pytest.fail(f"bare {constant} in JSON")


def _rows(text: str) -> list[dict]:
    """The JSON lines of ``text``, parsed strictly (a bare NaN / Infinity fails the test)."""
    return [json.loads(line, parse_constant=_refuse) for line in text.splitlines() if line.startswith("{")]


def _assert_spread(row: dict, *names: str) -> None:
    """Each figure is reported as name_median / name_min / name_max with min <= median <= max."""
    for name in names:
        low, mid, high = (row[f"{name}_{k}"] for k in ("min", "median", "max"))
        assert low <= mid <= high, (name, low, mid, high)


def test_time_runs_warms_up_then_times_at_least_three_runs():
    calls = []
    runs = timing.time_runs(lambda: calls.append(len(calls)) or len(calls), 3)
    assert len(calls) == 4 and runs.results == [2, 3, 4] and runs.result == 4  # call 1 was the warm-up
    assert len(runs.wall) == len(runs.cpu) == 3
    assert runs.wall_stats.min <= runs.wall_stats.median <= runs.wall_stats.max
    with pytest.raises(ValueError, match=">= 3"):
        timing.time_runs(lambda: None, 2)


def test_time_interleaved_alternates_after_one_warm_up_each():
    order = []
    times = timing.time_interleaved({"a": lambda: order.append("a"), "b": lambda: order.append("b")}, 3)
    assert order == ["a", "b"] * 4 and {k: len(v) for k, v in times.items()} == {"a": 3, "b": 3}


def test_stats_are_median_min_max_and_name_their_fields():
    got = timing.stats([3.0, 1.0, 2.0, 10.0])
    assert got == (2.5, 1.0, 10.0)
    assert got.fields("encode_s", 1) == {"encode_s_median": 2.5, "encode_s_min": 1.0, "encode_s_max": 10.0}
    with pytest.raises(ValueError, match=">= 3"):
        timing.stats([1.0, 2.0])


@pytest.mark.parametrize(
    "module, flag",
    [("tokenizer", "--repeats"), ("data", "--repeats"), ("eval", "--repeats"), ("uv_export", "--repeats"),
     ("uv_backends", "--repeats"), ("sampler", "--repeats"), ("sampler", "--runs"), ("model", "--repeats"),
     ("attention", "--repeats"), ("accelerator", "--steps"), ("accelerator", "--sample-repeats"),
     ("packing", "--repeats")],
)  # fmt: skip
def test_benchmarks_refuse_fewer_than_three_timed_runs(module, flag, capsys):
    main = importlib.import_module(f"benchmarks.{module}").main
    with pytest.raises(SystemExit) as exit_info:
        main([flag, "2"])
    assert exit_info.value.code == 2 and " must be >= 3" in capsys.readouterr().err


def test_tokenizer_benchmark_reports_median_min_max(tmp_path, capsys):
    from benchmarks import tokenizer

    assert tokenizer.main([str(tmp_path), "--sizes", "1000", "--repeats", "3"]) == 0  # no mesh files there
    rows = _rows(capsys.readouterr().out)
    summary = rows.pop()
    assert summary["summary"] and [(r["mesh"], r["mode"]) for r in rows] == [
        ("torus_1000", "tri"), ("torus_1000", "quad"), ("edge_fan_20000", "tri"), ("edge_fan_20000", "quad")
    ]  # fmt: skip
    for row in rows:
        assert row["repeats"] == 3 and "encode_s" not in row  # the old best-of-N field is gone
        _assert_spread(row, "encode_s", "encode_cpu_s", "decode_s", "decode_cpu_s", "encode_faces_per_s",
                       "encode_faces_per_s_cpu", "decode_tokens_per_s", "decode_tokens_per_s_cpu")  # fmt: skip
    fan = [r for r in rows if r["mesh"] == "edge_fan_20000" and r["mode"] == "quad"][0]
    assert summary["min_encode_faces_per_s_cpu_quad_10k+"] == fan["encode_faces_per_s_cpu_median"]


def test_data_benchmark_reports_median_min_max(capsys):
    from benchmarks import data

    data.main(["--faces", "400", "--num-points", "256", "--window", "64", "--examples", "4",
               "--batch-size", "2", "--repeats", "3"])  # fmt: skip
    stages, pipeline = _rows(capsys.readouterr().out)
    names = [f"{k}_ms" for k in (*data.STAGES, "total")]
    assert stages["name"] == "stages" and stages["repeats"] == 3
    _assert_spread(stages, *names)
    assert pipeline["name"] == "pipeline" and pipeline["examples"] == 4
    _assert_spread(pipeline, "examples_per_s_per_core", "examples_per_s_wall", "cpu_s", "wall_s")
    _assert_spread(pipeline["time_split_ms"], *names)


def test_packing_benchmark_reports_fill_and_interleaved_step_times_against_unpacked(capsys):
    from benchmarks import packing

    tiny = [
        "model.width=32",
        "model.heads=2",
        "model.encoder.width=32",
        "model.encoder.heads=2",
        "model.encoder.num_latents=8",
        "model.levels=[1,1,1]",
        "data.num_points=64",
        "data.parametric.num_train=30",
        "data.parametric.num_heldout=6",
        "train.batch_size=2",
        # Meshes of <= 24 faces (56-188 tokens) in 256-token rows (the config's: 512): two fit in a row.
        "data.filters.max_faces=24",
        "data.window=256",
        "model.window=256",
    ]
    packing.main(["--slots", "2", "--batches", "4", "--repeats", "3", *[f"--set={o}" for o in tiny]])
    rows = _rows(capsys.readouterr().out)
    fills = {r["pack_slots"]: r for r in rows if r["name"] == "packing_fill"}
    steps = {r["pack_slots"]: r for r in rows if r["name"] == "packing_step"}
    assert set(fills) == set(steps) == {None, 2}
    assert fills[None]["meshes_per_batch"] == 2 and fills[2]["meshes_per_batch"] > 2
    assert fills[2]["fill"] > fills[None]["fill"]
    for row in steps.values():
        _assert_spread(row, "step_s")


def test_eval_benchmark_reports_median_min_max(tmp_path, monkeypatch, capsys):
    from benchmarks import eval as bench_eval

    small = bench_eval._sphere(1)
    monkeypatch.setattr(bench_eval, "SHARED", tmp_path)  # no shared meshes: no OBJ-loading variant
    monkeypatch.setattr(bench_eval, "_mesh", lambda name, sub: ("icosphere1", small))
    assert bench_eval.main(["--quick", "--repeats", "3"]) == 0
    bench_eval.bench_unwrap(3)
    bench_eval.bench_render(3)
    rows = _rows(capsys.readouterr().out)
    assert [r["bench"] for r in rows] == ["metrics_pair"] + ["unwrap"] * 6 + ["render_grid"]
    # a closed one-island sphere's LSCM gives inf distortion: written as null, and named
    assert any(r.get("non_finite") for r in rows if r.get("backend") == "lscm")
    for row in rows:
        assert all(row[key] is None for key in row.get("non_finite", []))
        _assert_spread(row, "seconds")


def test_peak_summary_takes_the_best_reading_and_flags_a_spread_over_15_percent():
    steady = peak_summary([100.0, 104.0, 98.0, 101.0])
    assert steady["peak_flops_per_s"] == 104.0 and steady["peak_median_flops_per_s"] == 100.5
    assert not steady["disturbed"]
    noisy = peak_summary([100.0, 70.0, 101.0])
    assert noisy["peak_flops_per_s"] == 101.0 and noisy["peak_spread"] == pytest.approx(0.31)
    assert noisy["disturbed"]
    # Either side of 15 %: a spread of 14 % is steady, 16 % is disturbed.
    assert not peak_summary([100.0, 86.0, 100.0])["disturbed"]
    assert peak_summary([100.0, 84.0, 100.0])["disturbed"]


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
    # The MFU divides by the best peak reading (as the trainer's one reading is a best of products).
    want = row["model_flops_per_step"] / row["step_time_s"] / max(row["peak_readings"])
    assert row["mfu"] == pytest.approx(want, rel=1e-9)


def test_train_benchmark_refuses_fewer_than_three_steps():
    proc = subprocess.run([sys.executable, "-m", "benchmarks.train", "--steps", "2"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2 and "--steps must be >= 3" in proc.stderr


def test_schedule_days_scale_with_batch_and_inversely_with_chips_and_mfu(capsys):
    from benchmarks import schedule

    assert schedule.main(["--slices", "v5p-64", "v5p-128", "--mfu", "1.0", "0.5"]) == 0
    rows = _rows(capsys.readouterr().out)
    stage = {(r["stage"], r["slice"], r["mfu"]): r for r in rows if r["name"] == "schedule_stage"}
    one = stage[("stage1_tri", "v5p-64", 1.0)]
    assert one["days"] == pytest.approx(2 * stage[("stage1_tri", "v5p-128", 1.0)]["days"])
    assert stage[("stage1_tri", "v5p-64", 0.5)]["days"] == pytest.approx(2 * one["days"])
    # Stage II: 256 windows per step (4 x stage I's 64, same window and points).
    assert stage[("stage2_uv", "v5p-64", 1.0)]["model_flops_per_step"] == pytest.approx(
        4 * one["model_flops_per_step"]
    )
    assert one["seconds_per_step"] == pytest.approx(one["model_flops_per_step"] / (64 * 459e12))
    totals = [r for r in rows if r["name"] == "schedule_total"]
    assert len(totals) == 4 and all(t["days"] > 0 for t in totals)
    assert schedule.main(["--mfu", "0"]) == 2


def test_logging_overhead_runs_each_side_equally_often_in_abba_order():
    from benchmarks.logging_overhead import abba_order

    assert abba_order(4) == [False, True, True, False, False, True, True, False]
    order = abba_order(3)
    assert order.count(False) == order.count(True) == 3
    # A linear drift over the session: each side's mean position is the same for an even count.
    positions = {side: [i for i, s in enumerate(abba_order(4)) if s is side] for side in (False, True)}
    assert sum(positions[False]) == sum(positions[True])


def test_tpu_compile_profile_reads_stage_durations_and_per_fusion_lowering_time(tmp_path, capsys):
    """The libtpu log reader: stage durations in libtpu's units, each fusion's lowering time per
    compiler thread (two threads overlapping), attributed by its op_name to a model part and phase;
    its emitted bundles (the attempt that succeeded) and whether it is an async collective fusion."""
    from benchmarks import tpu_compile_profile as profile

    op = 'metadata={op_name="jit(train_step)/transpose(jvp(jit(_apply)))/decoder/level0/self_attn.project_qkv/dot_general"}'
    log = "\n".join([
        "I1224 02:12:29.689461   13475 deepsea_compiler_hlo_passes.cc:6241] HLO_PASSES stage duration: 7.5314550315s",
        "I1224 02:12:30.000000   11 lowering_emitter.cc:6037] Started lowering fusion.1",
        "I1224 02:12:30.500000   12 lowering_emitter.cc:6037] Started lowering fusion.2",
        f"I1224 02:12:31.000000   12 lowering_emitter.cc:5588]  XLA TPU Compiler reporting instr:%fusion.2 = bf16[4] fusion(), {op}",
        "I1224 02:12:32.500000   11 lowering_emitter.cc:6139] Finished lowering fusion.1",
        "I1224 02:12:33.000000   12 lowering_emitter.cc:6139] Finished lowering fusion.2",
        "I1224 02:12:33.100000   11 lowering_emitter.cc:3962] New LLO allocation 0x7f found for %fusion.1 = "
        "bf16[4] fusion(%p), kind=kOutput, calls=%async_collective_fusion.1, metadata={}",
        "I1224 02:12:33.200000   11 lowering_emitter.cc:5485] SEQUENTIAL_TRY_END: hlo=fusion.1 attempt=1 "
        "retry_count=0 bounds=[N/A] retry_opt=false status=RESOURCE_EXHAUSTED vmem=0 overlay_bundles=9999",
        "I1224 02:12:33.300000   11 lowering_emitter.cc:5485] SEQUENTIAL_TRY_END: hlo=fusion.1 attempt=2 "
        "retry_count=1 bounds=[N/A] retry_opt=false status=OK vmem=12 overlay_bundles=3000 cycles=0",
        "I1224 02:12:33.400000   12 lowering_emitter.cc:5485] SEQUENTIAL_TRY_END: hlo=fusion.2 attempt=1 "
        "retry_count=0 bounds=[N/A] retry_opt=false status=OK vmem=12 overlay_bundles=1000 cycles=0",
        "I1224 02:15:34.155745   13552 deepsea_compiler_base.cc:3931] BACKEND_PASSES stage duration: 3m4.03652119075s",
    ])  # fmt: skip
    path = tmp_path / "libtpu.log"
    path.write_text(log + "\n")
    assert profile.main(["--log", str(path), "--top", "1"]) == 0
    stages, fusions = _rows(capsys.readouterr().out)
    assert stages["hlo_passes_s"] == 7.53 and stages["backend_passes_s"] == pytest.approx(184.04, abs=0.01)
    assert fusions["fusions"] == 2 and fusions["lowering_cpu_s"] == 5.0  # 2.5 s each, overlapping
    assert fusions["by_part"] == {"self-attention projections": 2.5, "unnamed": 2.5}
    assert fusions["by_phase"] == {"backward": 2.5, "forward": 2.5}
    assert fusions["top"][0][0] == 2.5 and len(fusions["top"]) == 1
    # Code size: the OK attempt's bundles (the failed first try of fusion.1 is not what was emitted).
    assert fusions["bundles"] == 4000
    assert fusions["by_part_bundles"] == {"unnamed": 3000, "self-attention projections": 1000}
    assert fusions["ms_per_kilobundle"] == 1250.0  # 5 s over 4,000 bundles
    assert fusions["async_collective"] == {"fusions": 1, "lowering_cpu_s": 2.5, "bundles": 3000}
    assert fusions["seconds_bundles_correlation"] is None  # two fusions: too few to correlate
    assert profile._correlation([1, 2, 3], [2, 4, 6]) == 1.0
    assert profile._correlation([1, 1, 1], [1, 2, 3]) is None  # no spread
    (tmp_path / "empty.log").write_text("nothing\n")
    assert profile.main(["--log", str(tmp_path / "empty.log")]) == 2


def test_tpu_compile_profile_names_the_steps_parts_outside_the_model():
    """The train step's own scopes (optimizer, gradient norm, micro-batch sum) are parts of the
    profile, not "other"; a model scope still wins over them."""
    from benchmarks import tpu_compile_profile as profile

    step = "jit(train_step)"
    assert profile.part_of(f"{step}/optimizer_update/add", "fusion.1") == "optimizer (AdamW, NaN guard)"
    assert profile.part_of(f"{step}/grad_norm/reduce_sum", "fusion.2") == "gradient norm"
    accumulate = f"{step}/while/body/closed_call/grad_accumulate/add"
    assert profile.part_of(accumulate, "fusion.3") == "micro-batch gradient sum"
    assert profile.part_of(f"{step}/while/body/decoder/level0/mlp_block/dot_general", "f") == "decoder MLP"
    assert profile.part_of(f"{step}/while/body/closed_call/add", "fusion.4") == "other"
