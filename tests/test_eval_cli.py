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
    ],
)
def test_bad_arguments_exit_with_a_usage_error(dirs, capsys, argv, message):
    pred, gt = dirs
    base = ["--pred", str(pred), "--gt", str(gt)]
    with pytest.raises(SystemExit) as exc:
        main(base + argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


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
