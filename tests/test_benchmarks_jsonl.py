"""benchmarks.jsonl: every benchmark line is strict JSON, a non-finite number null and named."""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np
import pytest

from benchmarks.jsonl import emit, strict


def _strict_loads(line: str):
    def refuse(constant):
        raise ValueError(f"bare {constant} in JSON")

    return json.loads(line, parse_constant=refuse)


def test_nested_non_finite_values_become_null_and_are_named(capsys):
    record = {
        "name": "unwrap",
        "seconds_median": 0.5,
        "angle_distortion": float("inf"),
        "split": {"encode_ms": float("nan"), "decode_ms": 1.0, "deeper": {"x": -math.inf}},
        "readings": [1.0, float("nan"), {"y": float("inf")}],
        "pair": (2.0, float("-inf")),
        "ok": True,
        "none": None,
    }
    emit(record)
    (line,) = capsys.readouterr().out.splitlines()
    got = _strict_loads(line)
    assert got == {
        "name": "unwrap",
        "seconds_median": 0.5,
        "angle_distortion": None,
        "split": {"encode_ms": None, "decode_ms": 1.0, "deeper": {"x": None}},
        "readings": [1.0, None, {"y": None}],
        "pair": [2.0, None],
        "ok": True,
        "none": None,
        "non_finite": ["angle_distortion", "split.encode_ms", "split.deeper.x", "readings.1", "readings.2.y", "pair.1"],
    }  # fmt: skip
    assert math.isinf(record["angle_distortion"]) and "non_finite" not in record  # the input is not changed


def test_finite_record_gets_no_non_finite_field_and_keywords_merge(capsys):
    emit({"a": 1, "b": 2.5}, c="x")
    emit(d=[1, 2])
    lines = capsys.readouterr().out.splitlines()
    assert [_strict_loads(line) for line in lines] == [{"a": 1, "b": 2.5, "c": "x"}, {"d": [1, 2]}]


def test_numpy_scalars_and_arrays_become_python_types():
    got = strict(
        {
            "f32": np.float32(1.5),
            "f64_nan": np.float64("nan"),
            "i64": np.int64(7),
            "flag": np.bool_(True),
            "array": np.array([[1.0, np.inf], [3.0, 4.0]], np.float32),
            "ints": np.arange(3),
            np.int64(5): "numpy key",
        }
    )
    assert got == {
        "f32": 1.5,
        "f64_nan": None,
        "i64": 7,
        "flag": True,
        "array": [[1.0, None], [3.0, 4.0]],
        "ints": [0, 1, 2],
        5: "numpy key",
        "non_finite": ["f64_nan", "array.0.1"],
    }
    assert type(got["f32"]) is float and type(got["i64"]) is int and type(got["flag"]) is bool
    assert all(type(v) is int for v in got["ints"])
    _strict_loads(json.dumps(got, allow_nan=False))


def test_existing_non_finite_list_is_extended():
    assert strict({"non_finite": ["earlier"], "x": float("nan")})["non_finite"] == ["earlier", "x"]


def test_the_strict_parser_refuses_what_plain_json_dumps_writes():
    with pytest.raises(ValueError, match="Infinity"):
        _strict_loads(json.dumps({"x": float("inf")}))


def test_benchmarks_print_json_lines_only_through_emit():
    root = pathlib.Path(__file__).resolve().parents[1] / "benchmarks"
    skip = {"jsonl.py"}
    offenders = [
        str(p.relative_to(root))
        for p in sorted(root.rglob("*.py"))
        if p.name not in skip and "json.dumps" in p.read_text()
    ]
    assert offenders == []
