"""`python -m sato_jax.evaluate`: pairing by name, JSON lines, failures counted, sheet, UV output."""

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from sato_jax.eval.pairing import pair_paths
from sato_jax.evaluate import main
from sato_jax.mesh import load_mesh

BOX_V = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]
BOX_Q = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]


def write_box(path: pathlib.Path, scale=(1.0, 1.0, 1.0)) -> pathlib.Path:
    """A quad box OBJ whose six sides are six UV islands (each side has its own vt corners)."""
    lines = [f"v {x * scale[0]} {y * scale[1]} {z * scale[2]}" for x, y, z in BOX_V]
    for k, quad in enumerate(BOX_Q):
        lines += ["vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1"]
        lines.append("f " + " ".join(f"{v + 1}/{4 * k + c + 1}" for c, v in enumerate(quad)))
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def dirs(tmp_path):
    pred, gt = tmp_path / "pred", tmp_path / "gt"
    pred.mkdir(), gt.mkdir()
    write_box(gt / "a.obj"), write_box(pred / "a.obj")
    write_box(gt / "b.obj"), write_box(pred / "b.obj", scale=(1.0, 0.8, 1.0))
    write_box(gt / "empty.obj"), (pred / "empty.obj").write_text("v 0 0 0\n")
    write_box(gt / "missing.obj")
    write_box(pred / "stray.obj")
    return pred, gt


def run_json(capsys, *argv):
    assert main([*argv, "--json"]) == 0
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def test_directories_pair_by_name_and_bad_predictions_count_as_failures(dirs, capsys):
    pred, gt = dirs
    lines = run_json(capsys, "--pred", str(pred), "--gt", str(gt), "--points", "2000")
    records, summary = lines[:-1], lines[-1]
    assert [pathlib.Path(r["gt"]).stem for r in records] == ["a", "b", "empty", "missing"]
    for r in records:
        assert set(r) == {"pred", "gt", "nc", "cd", "hd", "f1", "error"}
    assert records[2]["error"].endswith("mesh has no faces") and records[2]["cd"] is None
    assert "no prediction named missing" in records[3]["error"] and records[3]["pred"] is None
    assert summary["summary"] is True
    assert (summary["pairs"], summary["evaluated"], summary["failed"]) == (4, 2, 2)
    assert summary["unmatched_pred"] == [str(pred / "stray.obj")]
    assert summary["cd"] == pytest.approx((records[0]["cd"] + records[1]["cd"]) / 2)


def test_same_samples_make_a_mesh_against_itself_perfect(dirs, capsys):
    pred, gt = dirs
    record = run_json(
        capsys, "--pred", str(pred / "a.obj"), "--gt", str(gt / "a.obj"), "--points", "3000", "--same-samples"
    )[0]
    assert (record["cd"], record["hd"], record["f1"]) == (0.0, 0.0, 1.0)
    assert record["nc"] == pytest.approx(1.0)


def test_uv_flag_adds_distortion_and_writes_unwrapped_objs(dirs, capsys, tmp_path):
    pred, gt = dirs
    out = tmp_path / "uv"
    lines = run_json(
        capsys, "--pred", str(pred), "--gt", str(gt), "--points", "1000", "--uv", "--uv-out", str(out)
    )
    a = lines[0]
    # Each box side is a flat square island: the unwrap is isometric.
    assert a["l2_stretch"] == pytest.approx(1.0) and a["angle_distortion"] == pytest.approx(1.0)
    assert a["sym_dirichlet"] == pytest.approx(4.0) and a["area_distortion"] == pytest.approx(0.0, abs=1e-9)
    assert (a["uv_islands"], a["uv_charts"]) == (6, 6) and a["gt_uv_islands"] == 6
    assert lines[-1]["l2_stretch"] == pytest.approx(1.0)
    written = load_mesh(out / "a_uv.obj")
    assert len(np.unique(written.face_island)) == 6 and np.all(written.faces[:, 3] >= 0)


def test_islands_from_groups_replace_the_vt_islands(tmp_path, capsys):
    path = write_box(tmp_path / "box.obj")
    lines = path.read_text().splitlines()
    # Two groups of three sides meeting at a box corner (bottom/front/right, top/back/left).
    faces = [ln for ln in lines if ln.startswith("f ")]
    rest = [ln for ln in lines if not ln.startswith("f ")]
    one, two = [faces[i] for i in (0, 2, 3)], [faces[i] for i in (1, 4, 5)]
    path.write_text("\n".join(rest + ["g one"] + one + ["g two"] + two) + "\n")
    args = ["--pred", str(path), "--gt", str(path), "--points", "500", "--uv"]
    assert run_json(capsys, *args)[0]["uv_islands"] == 6
    grouped = run_json(capsys, *args, "--islands", "groups")[0]
    assert grouped["uv_islands"] == 2 and grouped["error"] is None
    # Three sides around a corner (a cone point) cannot be flattened without area distortion.
    assert grouped["area_distortion"] > 0.01


def test_table_output_shows_rows_failures_and_means(dirs, capsys):
    pred, gt = dirs
    assert main(["--pred", str(pred), "--gt", str(gt), "--points", "1000"]) == 0
    out = capsys.readouterr().out
    assert "FAILED" in out and "mean" in out and "2/4 pairs evaluated, 2 failed" in out


def test_contact_sheet_png_is_written(dirs, tmp_path, capsys):
    pred, gt = dirs
    sheet = tmp_path / "sheet.png"
    assert (
        main(
            [
                "--pred",
                str(pred),
                "--gt",
                str(gt),
                "--points",
                "500",
                "--sheet",
                str(sheet),
                "--sheet-max",
                "2",
            ]
        )
        == 0
    )
    from PIL import Image

    assert Image.open(sheet).size == (600, 600)  # 2 columns x 2 rows of 300 px


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--pred", "/nonexistent/p.obj", "--gt", "/nonexistent/g.obj"], "no such file or directory"),
        (["--points", "0"], "--points must be >= 1"),
        (["--seed", "-1"], "--seed must be >= 0"),
    ],
)
def test_bad_arguments_exit_with_a_usage_error(dirs, capsys, argv, message):
    pred, gt = dirs
    base = ["--pred", str(pred), "--gt", str(gt)]
    with pytest.raises(SystemExit) as exc:
        main(base + argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_an_infinite_uv_distortion_stays_in_the_means_and_is_counted(tmp_path, capsys):
    """A prediction without islands unwrapped as one closed chart collapses (inf distortion): the
    worst result, so the means are inf and the pair is counted, not left out of a finite mean."""
    pred, gt = tmp_path / "pred", tmp_path / "gt"
    pred.mkdir(), gt.mkdir()
    write_box(gt / "a.obj"), write_box(gt / "b.obj"), write_box(pred / "b.obj")
    (pred / "a.obj").write_text(
        "\n".join(
            [f"v {x} {y} {z}" for x, y, z in BOX_V] + ["f " + " ".join(str(v + 1) for v in q) for q in BOX_Q]
        )
    )
    args = ["--pred", str(pred), "--gt", str(gt), "--points", "2000", "--uv"]
    records = run_json(capsys, *args)
    assert records[0]["area_distortion"] is None and "area_distortion" in records[0]["null_reason"]
    assert records[1]["area_distortion"] == pytest.approx(0.0, abs=1e-9)  # b: the ideal box
    summary = records[-1]
    assert summary["evaluated"] == 2 and summary["area_distortion"] is None  # inf, written as null
    assert summary["non_finite_pairs"] == {"area_distortion": 1, "angle_distortion": 1, "sym_dirichlet": 1}
    assert summary["l2_stretch"] == pytest.approx((records[0]["l2_stretch"] + records[1]["l2_stretch"]) / 2)
    assert main(args) == 0
    table = capsys.readouterr().out.splitlines()
    mean_row = next(line for line in table if line.startswith("mean"))
    assert mean_row.split()[6:] == ["inf", "inf", "inf"]
    assert table[-1].endswith("not finite (pairs): area 1, angle 1, dirichlet 1")


def test_pred_file_pairs_with_same_stem_in_gt_directory(dirs):
    pred, gt = dirs
    assert pair_paths(pred / "b.obj", gt).pairs == [(pred / "b.obj", gt / "b.obj")]
    with pytest.raises(ValueError, match="no ground truth named stray"):
        pair_paths(pred / "stray.obj", gt)
    with pytest.raises(ValueError, match="is a directory but --gt"):
        pair_paths(pred, gt / "a.obj")


def test_help_describes_every_flag():
    out = subprocess.run(
        [sys.executable, "-m", "sato_jax.evaluate", "--help"], capture_output=True, text=True, check=True
    ).stdout
    for flag in (
        "--pred",
        "--gt",
        "--json",
        "--points",
        "--seed",
        "--threshold",
        "--same-samples",
        "--uv",
        "--uv-backend",
        "--islands",
        "--uv-out",
        "--sheet",
        "--sheet-max",
    ):
        assert flag in out


def _generated_box(path: pathlib.Path) -> pathlib.Path:
    """The box as `generate` writes it: 2 islands (top+bottom, which share no edge, and the 4 walls)
    as g island_K groups with packed vt, through write_mesh."""
    from sato_jax.mesh import Mesh, write_mesh

    island = np.array([0, 0, 1, 1, 1, 1])
    return write_mesh(path, Mesh(np.array(BOX_V, float), np.array(BOX_Q, np.int64), island))


def test_island_source_is_chosen_per_side_and_reported(tmp_path, capsys):
    pred = _generated_box(tmp_path / "pred.obj")
    gt = write_box(tmp_path / "gt.obj")
    args = ["--pred", str(pred), "--gt", str(gt), "--points", "2000", "--uv"]
    record, summary = run_json(capsys, *args)
    # auto: the prediction's written ids (top+bottom is one island in 2 pieces), the gt's vt seams.
    assert (record["pred_island_source"], record["gt_island_source"]) == ("ids", "uv")
    assert (record["uv_islands"], record["uv_charts"], record["gt_uv_islands"]) == (2, 3, 6)
    assert record["warnings"] == [] and summary["warnings"] == []
    record = run_json(capsys, *args, "--pred-islands", "uv", "--gt-islands", "one")[0]
    assert (record["pred_island_source"], record["gt_island_source"]) == ("uv", "one")
    assert (record["uv_islands"], record["gt_uv_islands"]) == (3, 1)  # UV connectivity: 3 pieces
    record = run_json(capsys, *args, "--islands", "one", "--pred-islands", "ids")[0]
    assert (record["uv_islands"], record["gt_uv_islands"]) == (2, 1)


def test_a_mesh_without_islands_is_one_island_with_a_warning_never_silently(tmp_path, capsys):
    plain = tmp_path / "plain.obj"
    plain.write_text(
        "\n".join(
            [f"v {x} {y} {z}" for x, y, z in BOX_V]
            + [f"f {a + 1} {b + 1} {c + 1} {d + 1}" for a, b, c, d in BOX_Q]
        )
        + "\n"
    )
    gt = write_box(tmp_path / "gt.obj")
    assert main(["--pred", str(plain), "--gt", str(gt), "--points", "2000", "--uv", "--json"]) == 0
    captured = capsys.readouterr()
    record, summary = [json.loads(line) for line in captured.out.splitlines()]
    assert record["pred_island_source"] == "one" and record["uv_islands"] == 1
    assert "one island" in record["warnings"][0] and str(plain) in record["warnings"][0]
    assert summary["warnings"] == record["warnings"] and "warning:" in captured.err
    # Asking for explicit ids on a file without them is a failed pair naming the file (the only
    # pair: nothing evaluated, exit 2).
    argv = [
        "--pred",
        str(plain),
        "--gt",
        str(gt),
        "--points",
        "2000",
        "--uv",
        "--pred-islands",
        "ids",
        "--json",
    ]
    assert main(argv) == 2
    record = json.loads(capsys.readouterr().out.splitlines()[0])
    assert record["error"].startswith(str(plain)) and "no island ids" in record["error"]


def test_clean_removes_duplicate_and_zero_area_faces_before_the_metrics(tmp_path, capsys):
    gt = write_box(tmp_path / "gt.obj")
    dirty = tmp_path / "dirty.obj"
    text = gt.read_text() + "f 1/1 2/2 3/3 4/4\nv 0 0 0\nf 1 9 2\n"  # a repeated side, a zero-area face
    dirty.write_text(text)
    args = ["--pred", str(dirty), "--gt", str(gt), "--points", "2000", "--uv"]
    record, summary = run_json(capsys, *args, "--clean")
    cleaned = record["pred_clean"]
    assert cleaned["faces"][0] == 15 and cleaned["faces"][1] == 12  # 7 quads + 1 tri → 12 triangles left
    assert cleaned["vertices"] == [9, 8]
    assert record["gt_clean"]["faces"] == [12, 12] and record["error"] is None
    assert summary["clean_filters"][0] == "meshing_remove_duplicate_vertices"
    assert record["uv_islands"] == 6 and record["cd"] is not None
    assert "pred_clean" not in run_json(capsys, *args)[0]
