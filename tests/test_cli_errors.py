"""Issue 17, "nothing lost, nothing silent": every bad input is one error line (exit 2) or a counted,
reported skip; JSON output is strict; redirected logs get no progress-bar frames."""

from __future__ import annotations

import ast
import json
import os
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest
from train_helpers import truncate_checkpoint_arrays

from sato_jax.data import preprocess
from sato_jax.mesh import normalize_vertices
from sato_jax.sampling.condition import load_condition_points
from sato_jax.tokenizer import cli as tokenizer_cli

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TRI = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
_TOO_FEW = "face needs at least 3 corners, got 2"  # the reader's reason for `f 1 2`


def _strict(line: str):
    """json.loads that refuses NaN / Infinity (Python's json accepts them by default)."""

    def refuse(name):
        raise AssertionError(f"non-JSON constant {name} in {line!r}")

    return json.loads(line, parse_constant=refuse)


def _run(args, **kwargs):
    env = {**os.environ, "PYTHONPATH": REPO, "JAX_PLATFORMS": "cpu"}
    return subprocess.run([sys.executable, *args], cwd=REPO, env=env, timeout=300, **kwargs)


def _write_ply(path, xyz, normals=None, binary=True):
    props = ["x", "y", "z"] + (["nx", "ny", "nz"] if normals is not None else [])
    data = xyz if normals is None else np.concatenate([xyz, normals], axis=1)
    fmt = "binary_little_endian" if binary else "ascii"
    header = f"ply\nformat {fmt} 1.0\nelement vertex {len(xyz)}\n"
    header += "".join(f"property float {p}\n" for p in props) + "end_header\n"
    body = (
        data.astype("<f4").tobytes()
        if binary
        else "".join(" ".join(f"{v:.7g}" for v in row) + "\n" for row in data).encode()
    )
    path.write_bytes(header.encode() + body)
    return path


def _sphere(n=2000, seed=0):
    p = np.random.default_rng(seed).normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


# ----------------------------------------------------------------------------- generate --input PLY
@pytest.mark.parametrize("binary", [True, False])
def test_a_binary_or_ascii_ply_clouds_own_normals_are_used_exactly_and_none_is_estimated(tmp_path, binary):
    # Unit normals no estimate would give: each along a random axis with a random sign (half point
    # inwards), exact in float32, so they must come back bit for bit, in the file's point order.
    # (Radial normals on a sphere, as this test once wrote, pass even when they are estimated.)
    xyz = _sphere(400, seed=3)
    rng = np.random.default_rng(4)
    normals = np.zeros_like(xyz)
    normals[np.arange(len(xyz)), rng.integers(0, 3, len(xyz))] = rng.choice([-1.0, 1.0], len(xyz))
    said = []
    path = _write_ply(tmp_path / "n.ply", xyz, normals, binary=binary)
    got = load_condition_points(path, len(xyz), warn=said.append)  # every point: no subsampling
    assert said == []  # no "estimated" warning
    np.testing.assert_array_equal(got[:, 3:], normals.astype(np.float32))
    np.testing.assert_allclose(got[:, :3], normalize_vertices(xyz), atol=1e-6)  # the same order
    fewer = load_condition_points(path, 300, seed=1)  # subsampled: rows of the file, still exact
    rows = [int(np.flatnonzero(np.abs(got[:, :3] - p[:3]).max(1) < 1e-7)[0]) for p in fewer]
    assert len(set(rows)) == 300
    np.testing.assert_array_equal(fewer[:, 3:], got[rows, 3:])


@pytest.mark.parametrize("binary", [True, False])
def test_a_ply_cloud_without_normals_gets_estimated_outward_normals_and_one_warning(tmp_path, binary):
    xyz = _sphere(3000)
    said = []
    got = load_condition_points(_write_ply(tmp_path / "c.ply", xyz, binary=binary), 3000, warn=said.append)
    assert len(said) == 1 and "no normals" in said[0] and "estimated" in said[0] and "c.ply" in said[0]
    unit = got[:, :3] / np.linalg.norm(got[:, :3], axis=1, keepdims=True)
    assert (np.einsum("ij,ij->i", unit, got[:, 3:]) > 0.9).mean() > 0.99  # outward, consistently


# ----------------------------------------------------------------------------- generate: damaged checkpoint
def test_a_damaged_checkpoint_is_one_error_line_naming_the_step_directory(tmp_path):
    sys.path.insert(0, os.path.join(REPO, "tests"))
    from test_generate import save_workdir

    save_workdir(str(tmp_path / "run"))
    state = tmp_path / "run" / "checkpoints" / "7" / "state"
    truncate_checkpoint_arrays(state)
    np.save(tmp_path / "pts.npy", np.concatenate([_sphere(300), _sphere(300)], axis=1))
    argv = [
        "-m",
        "sato_jax.generate",
        "--checkpoint",
        str(tmp_path / "run"),
        "--input",
        str(tmp_path / "pts.npy"),
    ]
    res = _run(argv + ["--out", str(tmp_path / "o.obj")], capture_output=True, text=True)
    lines = res.stderr.splitlines()
    assert res.returncode == 2 and len(lines) == 1, res.stderr
    assert lines[0].startswith(f"error: {state.parent}: damaged checkpoint"), lines[0]
    assert res.stdout == ""


# ----------------------------------------------------------------------------- evaluate / preprocess: nothing done
def test_evaluate_exits_2_saying_why_when_no_pair_was_evaluated(tmp_path, capsys):
    from sato_jax import evaluate

    (tmp_path / "gt.obj").write_text(TRI + "f 1 2 3 4\n")
    (tmp_path / "pred.obj").write_text(TRI)  # no face
    rc = evaluate.main(["--pred", str(tmp_path / "pred.obj"), "--gt", str(tmp_path / "gt.obj"), "--json"])
    captured = capsys.readouterr()
    assert rc == 2
    assert "error: 0 of 1 pairs evaluated; first failure:" in captured.err and "pred.obj" in captured.err
    summary = _strict(captured.out.splitlines()[-1])
    assert summary["evaluated"] == 0 and summary["cd"] is None


def test_evaluate_json_records_hold_null_and_a_reason_instead_of_nan():
    from sato_jax.evaluate import strict_record

    got = strict_record({"pred": "p", "cd": float("nan"), "hd": float("inf"), "f1": 0.5, "error": None})
    assert got["cd"] is None and got["hd"] is None and got["f1"] == 0.5
    assert got["null_reason"] == "cd, hd: not finite"
    json.dumps(got, allow_nan=False)


def test_preprocess_on_a_folder_without_meshes_is_one_error_line_exit_2(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    assert preprocess.main(["--input", str(tmp_path / "in"), "--output", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("error: --input") and "no mesh files" in err[0]
    assert not (tmp_path / "out").exists()


def test_preprocess_counts_malformed_faces_it_skipped(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "m.obj").write_text(TRI + "f 1 2 3\nf 1 2\nf 1 3 4\n")
    # The 2-face mesh fails the default filters, so nothing is kept (exit 1); the reports still count.
    assert preprocess.main(["--input", str(tmp_path / "in"), "--output", str(tmp_path / "out")]) == 1
    captured = capsys.readouterr()
    assert "1 malformed face records skipped" in captured.err
    assert _strict(captured.out.splitlines()[-1])["faces_skipped"] == 1
    shard = json.loads((tmp_path / "out" / "shard-00000-of-00001.report.json").read_text())
    assert shard["skipped_faces_files"] == [
        {"path": "m.obj", "faces": 1, "first": "line 6: face needs at least 3 corners, got 2"}
    ]


def test_generate_input_says_the_malformed_faces_it_sampled_without_on_stderr(tmp_path, capsys):
    path = tmp_path / "m.obj"
    path.write_text(TRI + "f 1 2 3\nf 1 2\nf 1 3 9\nf 1 3 4\n")  # 2 malformed: 2 corners, vertex 9
    points = load_condition_points(path, 200, seed=0)  # generate --input's reader, its stderr warn
    err = capsys.readouterr().err.splitlines()
    assert points.shape == (200, 6) and np.allclose(points[:, 5], 1)  # both kept faces lie in z = 0
    assert err == [f"warning: {path}: skipped 2 malformed face record(s) (first: line 6: {_TOO_FEW})"]
    (tmp_path / "ok.obj").write_text(TRI + "f 1 2 3 4\n")
    load_condition_points(tmp_path / "ok.obj", 50)
    assert capsys.readouterr().err == ""  # nothing skipped: nothing said


@pytest.mark.parametrize(
    "name, content, reason",
    [
        (
            "point.obj",
            "v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n",
            "the mesh has no surface (all 1 faces have zero area)",
        ),
        (
            "line.obj",
            "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n",
            "the mesh has no surface (all 1 faces have zero area)",
        ),
        ("same.npy", None, "all 40 points coincide"),
    ],
)
def test_generate_input_without_a_shape_is_refused_naming_the_file(tmp_path, name, content, reason):
    """A condition with nothing to condition on (every face degenerate, every point at one place)
    is an error naming the file — not a cloud of copies of one point that the model then answers."""
    from sato_jax.sampling.condition import ConditionInputError

    path = tmp_path / name
    if content is None:
        np.save(path, np.tile([0.5, 0.5, 0.5, 0.0, 0.0, 1.0], (40, 1)))
    else:
        path.write_text(content)
    with pytest.raises(ConditionInputError, match=re.escape(reason)) as err:
        load_condition_points(path, 64)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    "tool, argv",
    [
        ("generate", ["--checkpoint", "{tmp}", "--input", "{tmp}/m.obj", "--out", "{blocked}/g.obj"]),
        ("evaluate", ["--pred", "{tmp}/m.obj", "--gt", "{tmp}/m.obj", "--sheet", "{blocked}/s.png"]),
        ("evaluate", ["--pred", "{tmp}/m.obj", "--gt", "{tmp}/m.obj", "--uv", "--uv-out", "{blocked}"]),
        ("render", ["{tmp}/m.obj", "--out", "{blocked}/r.png"]),
        ("train", ["--config", "configs/tiny.yaml", "--workdir", "{blocked}"]),
        ("data.preprocess", ["--input", "{tmp}", "--output", "{blocked}"]),
        ("model.summary", ["--config", "configs/tiny.yaml", "--write-sharding", "{blocked}/x.json"]),
    ],
)
def test_an_output_path_behind_a_file_is_one_error_line_before_any_work(tmp_path, capsys, tool, argv):
    """Every CLI that writes checks its output path first: a path under an existing file (or a
    directory output that is a file) is one error line naming it, exit 2 — not a FileExistsError
    traceback after the samples were drawn or the metrics printed."""
    import importlib

    (tmp_path / "m.obj").write_text(TRI + "f 1 2 3 4\n")
    blocked = tmp_path / "m.obj"  # a file where a directory is needed
    argv = [a.format(tmp=tmp_path, blocked=blocked) for a in argv]
    main = importlib.import_module(f"sato_jax.{tool}").main
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse's parser.error
        code = exit_.code
    err = capsys.readouterr().err.strip().splitlines()  # argparse's errors come after its usage lines
    errors = [line for line in err if "error: " in line]
    assert code == 2 and errors == err[-1:] and f"{blocked}" in err[-1] and "not a directory" in err[-1], err
    assert not any("Traceback" in line for line in err)


def test_evaluate_says_the_malformed_faces_each_side_was_read_without(tmp_path, capsys):
    from sato_jax import evaluate

    (tmp_path / "gt.obj").write_text(TRI + "f 1 2 3 4\nf 1 2\n")
    (tmp_path / "pred.obj").write_text(TRI + "f 1 2 3 4\n")
    argv = ["--pred", str(tmp_path / "pred.obj"), "--gt", str(tmp_path / "gt.obj"), "--points", "500"]
    assert evaluate.main([*argv, "--json"]) == 0
    captured = capsys.readouterr()
    warned = [line for line in captured.err.splitlines() if "malformed" in line]
    assert warned == [
        f"warning: {tmp_path / 'gt.obj'}: skipped 1 malformed face record(s) (first: line 6: {_TOO_FEW})"
    ]
    assert _strict(captured.out.splitlines()[0])["error"] is None
    assert evaluate.main([*argv, "--json", "--uv"]) == 0  # --uv: the record's warnings hold it too
    record = _strict(capsys.readouterr().out.splitlines()[0])
    assert [w for w in record["warnings"] if "malformed" in w] == [warned[0].removeprefix("warning: ")]


# ----------------------------------------------------------------------------- tokenizer CLI rows
def test_tokenizer_json_never_holds_nan_and_says_why_a_value_is_null(tmp_path, capsys):
    (tmp_path / "deg.obj").write_text("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n")  # nothing left after clean-up
    assert tokenizer_cli.main([str(tmp_path / "deg.obj"), "--json"]) == 0
    row, summary = map(_strict, capsys.readouterr().out.splitlines())
    assert row["comp_rate"] is None and row["null_reason"] == "comp_rate: no face left after clean-up"
    assert row["faces_dropped_degenerate"] == 1 and summary["comp_rate"] is None and summary["null_reason"]
    assert tokenizer_cli.main([str(tmp_path / "missing.obj"), "--json"]) == 1  # no row: all means null
    summary = _strict(capsys.readouterr().out.splitlines()[-1])
    assert summary["tokens"] is None and summary["null_reason"] == "no mesh was tokenized"


def test_tokenizer_uv_on_a_mesh_without_uvs_warns_and_the_row_says_uv_source_none(tmp_path, capsys):
    (tmp_path / "m.obj").write_text(TRI + "f 1 2 3 4\n")
    assert tokenizer_cli.main([str(tmp_path / "m.obj"), "--json", "--uv"]) == 0
    captured = capsys.readouterr()
    row = _strict(captured.out.splitlines()[0])
    assert row["uv"] is False and row["uv_source"] == "none"
    assert "warning:" in captured.err and "--uv, but the mesh has no UVs" in captured.err
    # Where the islands came from, as the reader says (this read "vt" for island-id groups too).
    (tmp_path / "ids.obj").write_text(TRI + "g island_0\nf 1 2 3\ng island_5\nf 1 3 4\n")
    (tmp_path / "vt.obj").write_text(TRI + "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\n")
    for name, source in (("ids.obj", "ids"), ("vt.obj", "uv")):
        assert tokenizer_cli.main([str(tmp_path / name), "--json", "--uv"]) == 0
        assert _strict(capsys.readouterr().out.splitlines()[0])["uv_source"] == source


def test_tokenizer_rows_report_skipped_and_dropped_faces(tmp_path, capsys):
    (tmp_path / "m.obj").write_text(
        TRI + "f 1 2 3\nf 1 2\nf 1 2 3\nf 1 3 4\n"
    )  # one malformed, one duplicate
    assert tokenizer_cli.main([str(tmp_path / "m.obj"), "--json"]) == 0
    captured = capsys.readouterr()
    row = _strict(captured.out.splitlines()[0])
    assert row["faces_skipped"] == 1 and row["faces_dropped_duplicate"] == 1 and row["faces"] == 2
    assert "skipped 1 malformed face record(s) (first: line 6:" in captured.err
    assert "clean-up dropped 1 face(s) (0 degenerate, 1 duplicate)" in captured.err
    assert tokenizer_cli.main([str(tmp_path / "m.obj")]) == 0  # the table has the counts too
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[-2:] == ["skip", "drop"] and table[1].split()[-2:] == ["1", "1"]


def test_tokenizer_says_a_folder_without_meshes_and_a_mesh_with_no_face_left(tmp_path, capsys):
    (tmp_path / "none").mkdir()
    (tmp_path / "point.obj").write_text("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n")
    assert tokenizer_cli.main([str(tmp_path / "none")]) == 1
    assert f"warning: {tmp_path / 'none'}: no mesh files (" in capsys.readouterr().err
    assert tokenizer_cli.main([str(tmp_path / "point.obj")]) == 0
    assert "no face is left to tokenize" in capsys.readouterr().err


# ----------------------------------------------------------------------------- progress bars
def test_redirected_stderr_gets_no_progress_bar_frames(tmp_path):
    meshes = tmp_path / "in"
    meshes.mkdir()
    for i in range(3):
        (meshes / f"m{i}.obj").write_text(TRI + "f 1 2 3 4\n")
    commands = [
        ["-m", "sato_jax.tokenizer", str(meshes)],
        # the one-quad meshes kept (else nothing kept is exit 1)
        [
            "-m",
            "sato_jax.data.preprocess",
            "--input",
            str(meshes),
            "--output",
            str(tmp_path / "out"),
            "--set",
            "data.filters.min_faces=1",
            "--set",
            "data.filters.max_vertex_face_ratio=10",
        ],  # fmt: skip
        ["-m", "sato_jax.evaluate", "--pred", str(meshes), "--gt", str(meshes), "--points", "500"],
    ]
    for argv in commands:
        log = tmp_path / "stderr.log"
        with open(log, "w") as f:
            res = _run(argv, stdout=subprocess.DEVNULL, stderr=f)
        text = log.read_text()
        assert res.returncode == 0, text
        assert "\r" not in text and "it/s" not in text and "mesh/s" not in text, (argv, text)


def test_every_progress_bar_in_the_code_hides_itself_off_a_terminal():
    # The subprocess test above covers three CLIs; this covers every bar (benchmarks included):
    # each tqdm(...) call names ``disable=`` (isatty, or None: tqdm's own TTY check).
    offenders = []
    for path in sorted(
        [*pathlib.Path(REPO, "sato_jax").rglob("*.py"), *pathlib.Path(REPO, "benchmarks").glob("*.py")]
    ):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call):
                name = (
                    node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
                )
                if name == "tqdm" and "disable" not in {k.arg for k in node.keywords}:
                    offenders.append(f"{path.relative_to(REPO)}:{node.lineno}")
    assert not offenders, offenders


# ----------------------------------------------------------------------------- CI strictness
def _pytest_without_meshes(tmp_path, ci: bool):
    (tmp_path / "no_meshes").mkdir(exist_ok=True)
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env.update(SATO_SHARED_MESHES=str(tmp_path / "no_meshes"), PYTHONPATH=REPO)
    if ci:
        env["CI"] = "true"
    cmd = [
        sys.executable,
        "-m",
        "pytest",
        "-q",
        "-rs",
        "-p",
        "no:cacheprovider",
        "tests/test_mesh_io.py",
        "-k",
        "shared",
    ]
    return subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)


def test_under_ci_a_missing_shared_meshes_folder_fails_the_run_with_a_message(tmp_path):
    res = _pytest_without_meshes(tmp_path, ci=True)
    assert res.returncode != 0
    assert "CI=true and real test meshes not found at" in res.stdout + res.stderr
    assert "SATO_SHARED_MESHES" in res.stdout + res.stderr


def test_outside_ci_real_mesh_tests_skip_saying_how_to_get_the_meshes(tmp_path):
    res = _pytest_without_meshes(tmp_path, ci=False)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "skipped" in res.stdout and "passed" not in res.stdout
    assert "set SATO_SHARED_MESHES=/path/to/meshes" in res.stdout


@pytest.mark.slow  # trains nothing, but compiles the sampler
def test_generate_with_redirected_stderr_writes_no_progress_bar_frames(tmp_path):
    sys.path.insert(0, os.path.join(REPO, "tests"))
    from test_generate import save_workdir

    save_workdir(str(tmp_path / "run"))
    np.save(tmp_path / "pts.npy", np.concatenate([_sphere(300), _sphere(300)], axis=1))
    argv = [
        "-m",
        "sato_jax.generate",
        "--checkpoint",
        str(tmp_path / "run"),
        "--input",
        str(tmp_path / "pts.npy"),
    ]
    # test_generate's ONE_ROW sampling program: compiled once per test run (the persistent cache).
    argv += ["--out", str(tmp_path / "o.obj"), "--max-tokens", "60", "--chunk-tokens", "8", "--fast-compile"]
    log = tmp_path / "stderr.log"
    with open(log, "w") as f:
        res = _run(argv, stdout=subprocess.DEVNULL, stderr=f)
    text = log.read_text()
    assert res.returncode == 0, text
    assert "\r" not in text and "tok/s" not in text, text
