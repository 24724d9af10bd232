"""Preprocessing CLI: shards + report.json, reject counts, re-runs skip finished shards, shard split."""

import json
import subprocess
import sys

import numpy as np
import pytest

from sato_jax.config import load_config
from sato_jax.data.pipeline import make_dataset
from sato_jax.data.preprocess import histogram, main
from sato_jax.data.procedural import generate
from sato_jax.data.records import list_shards
from sato_jax.data.sources import ArrayRecordSource

RELAXED = ["data.filters.min_faces=100", "data.filters.max_faces=3000"]


def _write_obj(path, mesh):
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in mesh.vertices]
    lines += ["f " + " ".join(str(i + 1) for i in row if i >= 0) for row in mesh.faces]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture
def mesh_dir(tmp_path):
    src = tmp_path / "in"
    (src / "sub").mkdir(parents=True)
    for i, fam in enumerate(["torus", "gear", "tube", "lathe", "stairs"]):
        _write_obj((src / "sub" if i % 2 else src) / f"m{i}.obj", generate(fam, i))
    (src / "empty.obj").write_text("")
    (src / "broken.obj").write_text("v 1 2\n")
    tiny = generate("cylinder", 0)
    tiny.faces = tiny.faces[:10]
    _write_obj(src / "tiny.obj", tiny)
    (src / "notes.txt").write_text("not a mesh, not listed")
    return src


def _set_args():
    return [arg for kv in RELAXED for arg in ("--set", kv)]


def _args(src, out, *extra):
    return ["--input", str(src), "--output", str(out), "--no-progress", *_set_args(), *extra]


def test_preprocess_writes_shards_and_a_report_counting_rejects_by_reason(mesh_dir, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(_args(mesh_dir, out, "--num-shards", "2")) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["files"] == 8 and report["records"] == 5
    assert report["shards_done"] == [0, 1] and report["shards_missing"] == []
    counts = report["counts"]
    assert counts["accepted"] == 5 and counts["too_few_faces"] == 1
    assert counts["unreadable"] == 1 and counts["empty"] == 1  # broken.obj; empty.obj has no faces
    assert sum(report["face_histogram_accepted"].values()) == 5
    assert sum(report["face_histogram_readable"].values()) == 6  # the unreadable two have no face count
    shard0 = json.loads((out / "shard-00000-of-00002.report.json").read_text())
    assert {r["reason"] for r in shard0["rejects"]} | {
        r["reason"] for r in json.loads((out / "shard-00001-of-00002.report.json").read_text())["rejects"]
    } == {"unreadable", "empty", "too_few_faces"}
    source = ArrayRecordSource(str(out))
    assert len(source) == 5
    assert len(list_shards(str(out))) == 2
    # Records are normalized: bbox centred, longest side 1.
    v = source.load(0).vertices
    assert np.isclose((v.max(0) - v.min(0)).max(), 1.0, atol=1e-6)
    # And the training pipeline reads them.
    cfg = load_config(
        None,
        overrides=[
            "data.source=arrayrecord",
            f"data.path={out}",
            "data.window=32",
            "data.num_points=64",
            "data.batch_size=2",
            *RELAXED,
        ],
    )
    with make_dataset(cfg.data, process_index=0, process_count=1) as it:
        batch = next(it)
    assert batch["inputs"].shape == (2, 32) and it.counts["accepted"] == 2


def test_files_the_reader_refuses_are_counted_under_their_own_reason(tmp_path, capsys):
    """NaN / inf coordinates, no faces, a face past the vertices: the reader's refusal is counted as
    non_finite / empty / bad_indices (docs/data.md's reasons), not all as unreadable."""
    src = tmp_path / "in"
    src.mkdir()
    tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"
    (src / "nan.obj").write_text("v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (src / "inf.obj").write_text("v inf 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (src / "nofaces.obj").write_text(tri)
    (src / "broken.obj").write_text("v 1 2\n")
    # a PLY whose face refers to vertex 7 of 3 (trimesh reads it; the OBJ reader skips such faces)
    (src / "badidx.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n"
    )
    out = tmp_path / "out"
    # Nothing kept of any shard: the report is written, and the exit status says so (1, one line).
    assert main(["--input", str(src), "--output", str(out), "--no-progress", *_set_args()]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("error: no mesh of the 5 under") and "report.json" in err
    counts = json.loads((out / "report.json").read_text())["counts"]
    assert {k: v for k, v in counts.items() if v} == {
        "non_finite": 2, "empty": 1, "unreadable": 1, "bad_indices": 1
    }, counts  # fmt: skip


def test_rerun_skips_finished_shards_and_shard_index_runs_one(mesh_dir, tmp_path, capsys):
    out = tmp_path / "out"
    base = _args(mesh_dir, out, "--num-shards", "3")
    assert main([*base, "--shard-index", "1"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["shards_done"] == [1] and report["shards_missing"] == [0, 2]
    mtime = (out / "shard-00001-of-00003.array_record").stat().st_mtime_ns
    capsys.readouterr()
    main(base)
    assert "shard 1: already done" in capsys.readouterr().err
    assert (out / "shard-00001-of-00003.array_record").stat().st_mtime_ns == mtime
    report = json.loads((out / "report.json").read_text())
    assert report["shards_done"] == [0, 1, 2] and report["records"] == 5
    main([*base, "--force", "--shard-index", "1"])
    assert (out / "shard-00001-of-00003.array_record").stat().st_mtime_ns != mtime


def test_worker_pool_gives_the_same_records_as_one_process(mesh_dir, tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    main(_args(mesh_dir, one))
    main(_args(mesh_dir, two, "--workers", "2"))
    a, b = ArrayRecordSource(str(one)), ArrayRecordSource(str(two))
    assert len(a) == len(b) == 5
    for i in range(5):
        np.testing.assert_array_equal(a.load(i).vertices, b.load(i).vertices)


def test_bad_arguments_exit_2_with_a_message(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(_args(tmp_path, tmp_path / "o", "--num-shards", "2", "--shard-index", "2"))
    assert info.value.code == 2 and "shard-index" in capsys.readouterr().err
    assert main(["--input", str(tmp_path / "missing"), "--output", str(tmp_path / "o")]) == 2
    assert "no such mesh directory" in capsys.readouterr().err


def test_a_full_config_file_sets_the_filters_and_a_bad_data_key_is_one_error(mesh_dir, tmp_path, capsys):
    # Only the data section is built: a full stage config (with a train-section typo) loads.
    config = ["--config", "configs/stage1_tri.yaml", "--set", "train.stepz=1"]
    assert main(_args(mesh_dir, tmp_path / "o", *config, "--set", "data.filters.max_faces=2999")) == 0
    assert json.loads((tmp_path / "o" / "report.json").read_text())["filters"]["max_faces"] == 2999
    capsys.readouterr()
    assert main(_args(mesh_dir, tmp_path / "bad", *config, "--set", "data.filters.min_facez=1")) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("error: ") and "unknown config key 'data.filters.min_facez'" in line


def test_help_documents_every_flag():
    cmd = [sys.executable, "-m", "sato_jax.data.preprocess", "--help"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0
    flags = "--input --output --num-shards --shard-index --workers --config --set --force --no-progress"
    for flag in flags.split():
        assert flag in res.stdout


def test_histogram_bins_every_value_once():
    h = histogram([0, 99, 100, 500, 15999, 16000, 10**6])
    assert sum(h.values()) == 7
    assert h["[0, 100)"] == 2 and h["[100, 250)"] == 1 and h["[8000, 16000)"] == 1 and h[">=64000"] == 1


# ----------------------------------------------------------------------------- GLB files in UV mode
UV_RELAXED = [*RELAXED, "data.uv=true", "data.filters.min_islands=2"]


def _glb_folder(root):
    """Procedural meshes as GLB: three written by write_mesh (UVs + per-vertex island ids), two
    with the island attribute stripped (islands only from UV connectivity, as in an artist's GLB).
    Returns {file stem: island count}."""
    import trimesh

    from sato_jax.mesh import write_mesh

    root.mkdir()
    want = {}
    for i, fam in enumerate(["torus", "gear", "tube", "lathe", "stairs"]):
        mesh = generate(fam, i, quad=False)
        path = write_mesh(root / f"g{i}.glb", mesh)
        if i >= 3:
            tm = trimesh.load(path, force="mesh", process=False)
            tm.vertex_attributes.clear()
            tm.export(path)
        want[f"g{i}"] = len(np.unique(mesh.face_island))
    return want


def test_preprocess_keeps_glb_islands_in_uv_mode(tmp_path, capsys):
    want = _glb_folder(tmp_path / "glb")
    out = tmp_path / "out"
    args = ["--input", str(tmp_path / "glb"), "--output", str(out), "--no-progress"]
    assert main([*args, *[a for kv in UV_RELAXED for a in ("--set", kv)]]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["counts"].get("no_uv_islands", 0) == 0
    assert report["records"] == report["counts"]["accepted"] == 5
    source = ArrayRecordSource(str(out))
    assert all(source.load(k).face_island is not None for k in range(len(source)))
    counts = sorted(len(np.unique(source.load(k).face_island)) for k in range(len(source)))
    assert counts == sorted(want.values())


def test_directory_pipeline_reads_glb_islands_in_uv_mode(tmp_path):
    _glb_folder(tmp_path / "glb")
    cfg = load_config(
        None,
        overrides=[
            "data.source=directory",
            f"data.path={tmp_path / 'glb'}",
            "data.eval_fraction=0",
            "data.window=64",
            "data.num_points=64",
            "data.batch_size=2",
            *UV_RELAXED,
        ],
    )
    with make_dataset(cfg.data, process_index=0, process_count=1) as it:
        batch = next(it)
        assert batch["inputs"].shape == (2, 64)
        assert it.counts["accepted"] >= 2 and it.counts.get("no_uv_islands", 0) == 0
