"""python -m sato_jax.tokenizer: per-mesh JSON rows, summary, failures counted, exit codes."""

from __future__ import annotations

import json
import subprocess
import sys

from tokenizer_meshes import QUAD_OBJ

from sato_jax.tokenizer.cli import ROW_KEYS, main

EXPECTED_KEYS = [
    "path", "mode", "uv", "uv_source", "faces", "vertices", "tokens", "comp_rate", "strips", "islands",
    "frac_c1", "frac_c2", "frac_c3", "encode_ms", "roundtrip", "faces_skipped",
    "faces_dropped_degenerate", "faces_dropped_duplicate", "null_reason",
]  # fmt: skip


def _mesh_dir(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "quads.obj").write_text(QUAD_OBJ)
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n")
    (tmp_path / "broken.obj").write_text("v 0 0 0\nf 1 2 3\n")
    (tmp_path / "notes.txt").write_text("not a mesh")  # ignored: not a mesh suffix
    return tmp_path


def test_json_output_has_one_row_per_mesh_then_a_summary_and_counts_failures(tmp_path, capsys):
    rc = main([str(_mesh_dir(tmp_path)), "--mode", "quad", "--uv", "--json"])
    out = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert rc == 0
    rows, summary = out[:-1], out[-1]
    assert list(ROW_KEYS) == EXPECTED_KEYS
    assert [sorted(r) for r in rows] == [sorted(EXPECTED_KEYS)] * 2
    by_name = {r["path"].rsplit("/", 1)[-1]: r for r in rows}
    assert set(by_name) == {"quads.obj", "tri.obj"}
    quads = by_name["quads.obj"]
    assert (
        quads["faces"] == 2 and quads["uv"] is True and quads["islands"] == 2 and quads["roundtrip"] is True
    )
    assert by_name["tri.obj"]["uv"] is False  # no vt: encoded without islands
    assert summary["summary"] is True and summary["meshes"] == 2 and summary["failed"] == 1
    assert summary["faces"] == 2.0 and summary["roundtrip"] == 1.0


def test_table_output_and_exit_code_one_when_nothing_tokenized(tmp_path, capsys):
    d = _mesh_dir(tmp_path)
    assert main([str(d / "tri.obj")]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:3] == ["mesh", "faces", "verts"] and table[1].startswith("tri.obj")
    assert table[-1].startswith("MEAN of 1")
    assert main([str(d / "broken.obj"), str(d / "missing.obj")]) == 1
    err = capsys.readouterr().err
    assert "broken.obj" in err and "missing.obj: no such file" in err and "0 tokenized, 2 failed" in err


def test_module_entry_point_prints_help_for_every_flag():
    res = subprocess.run(
        [sys.executable, "-m", "sato_jax.tokenizer", "--help"], capture_output=True, text=True
    )
    assert res.returncode == 0
    for flag in ("--mode", "--uv", "--json", "PATH"):
        assert flag in res.stdout
