"""The generalisation benchmark (issue #18): retrieval pieces, and a short end-to-end run.

The full proof is ``python -m benchmarks.generalize`` (configs/generalize.yaml, ~1 hour of CPU
training); the slow test runs the same script with a smaller model, 60 training meshes, 6 held-out
ones and 20 steps, so it proves the stages connect and the held-out loss falls, not the target.
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from conftest import env_optimised
from scipy.spatial import cKDTree

from benchmarks.generalize.retrieval import coarse_chamfer
from benchmarks.generalize.scoring import same_triangle_count, vertex_error_cells
from sato_jax.data.parametric import FAMILIES
from sato_jax.mesh import Mesh, chamfer_distance

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
SHORT_RUN = [
    "train.steps=20",
    "train.batch_size=4",
    "train.lr=3e-3",
    "train.warmup_steps=10",
    "train.log_every=10",
    "train.eval_every=10",
    "train.eval_batches=1",
    "checkpoint.every=10",
    "data.parametric.num_train=60",
    "data.parametric.num_heldout=6",
    "data.parametric.num_validation=6",
    "data.num_points=512",
    "model.width=64",
    "model.levels=[1,1,1]",
    "model.encoder.width=64",
    "model.encoder.num_latents=32",
]


def test_coarse_chamfer_matches_kdtree_chamfer_to_1e3_and_ranks_the_query_itself_first():
    rng = np.random.default_rng(0)
    bank = rng.random((37, 50, 3)).astype(np.float32)  # not a multiple of the chunk: padded
    query = bank[11] + 1e-4
    got = coarse_chamfer(query, bank, chunk=8)
    want = [
        (cKDTree(b).query(query)[0].mean() + cKDTree(query).query(b)[0].mean()) / 2
        for b in bank.astype(np.float64)
    ]
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-3)  # float32 expansion: coarse
    assert int(np.argmin(got)) == 11
    assert chamfer_distance(bank[3].astype(np.float64), bank[3].astype(np.float64)) == 0.0


def test_vertex_error_is_the_median_nearest_ground_truth_vertex_distance_in_grid_cells():
    # a tetrahedron's corners, far apart (over 200 cells): each moved vertex stays nearest its own
    gt = Mesh(
        np.array([[-0.4, -0.4, -0.4], [0.4, -0.4, -0.4], [0, 0.4, -0.4], [0, 0, 0.4]]), np.array([[0, 1, 2]])
    )
    assert vertex_error_cells(gt, gt) == 0.0
    offsets = np.array([[3.0, 0.0, 4.0], [0.0, 1.0, 0.0], [0.0, 0.0, -2.0], [6.0, 8.0, 0.0]]) / 512
    moved = Mesh(gt.vertices + offsets, gt.faces)  # 5, 1, 2 and 10 cells away: median 3.5
    assert vertex_error_cells(moved, gt) == pytest.approx(3.5, abs=1e-3)
    assert vertex_error_cells(None, gt) is None


@pytest.mark.slow
def test_triangle_count_match_counts_a_quad_as_two_triangles_whatever_its_pairing():
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64)
    quad = Mesh(square, np.array([[0, 1, 2, 3]]))
    two_triangles = Mesh(square, np.array([[0, 1, 3, -1], [1, 2, 3, -1]]))  # the other diagonal
    one_triangle = Mesh(square, np.array([[0, 1, 2, -1]]))
    assert same_triangle_count(two_triangles, quad) and same_triangle_count(quad, two_triangles)
    assert not same_triangle_count(one_triangle, quad)
    assert not same_triangle_count(None, quad)  # nothing decoded


def test_checkpoint_plot_with_a_fixed_checkpoint_is_refused_before_any_work(tmp_path, capsys):
    from benchmarks.generalize.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["--workdir", str(tmp_path / "none"), "--skip-train", "--checkpoint-step", "10",
              "--checkpoint-plot", str(tmp_path / "c.png")])  # fmt: skip
    assert exit_info.value.code == 2 and "--checkpoint-plot" in capsys.readouterr().err
    assert not (tmp_path / "c.png").exists()


def test_short_generalize_run_lowers_heldout_loss_and_every_generation_decodes(tmp_path):
    workdir = tmp_path / "run"
    cmd = [sys.executable, "-m", "benchmarks.generalize", "--workdir", str(workdir), "--no-progress"]
    for item in SHORT_RUN:
        cmd += ["--set", item]
    cmd += [
        "--eval-points",
        "20000",
        "--f1-points",
        "20000",
        "--select-f1-points",
        "20000",
        "--select-shortlists",
        "2,8",
        # two temperatures under one top-p: one sampling program for both rows (top-p 1 switches the
        # filters off, a second compile of ~15 s)
        "--select-temperatures",
        "0.5,0.7",
        "--select-top-p",
        "0.9",
        "--select-best-of",
        "1,2",
        "--select-checkpoints",
        "2",
        "--bootstrap-resamples",
        "200",
        "--workers",
        "1",
    ]
    cmd += [
        "--grid",
        str(tmp_path / "grid.png"),
        "--grid-per-family",
        "1",
        "--loss-plot",
        str(tmp_path / "loss.png"),
        "--faces-plot",
        str(tmp_path / "faces.png"),
        "--checkpoint-plot",
        str(tmp_path / "checkpoints.png"),
    ]
    env = {**env_optimised(), "JAX_PLATFORMS": "cpu"}  # run-bound: XLA's default optimisation
    done = subprocess.run(cmd, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]

    rows = [json.loads(line) for line in done.stdout.splitlines()]
    split = rows[0]
    assert split["name"] == "split_check" and split["train_meshes"] == 60
    assert split["heldout_meshes"] == 6 and split["validation_meshes"] == 6
    assert split["min_heldout_train_param_distance"] >= split["bound"] > 0
    assert split["all_validation_in_validation_strata"] and split["min_validation_train_param_distance"] > 0

    # every choice is made on validation, one row per candidate, before held-out is touched
    names = [r["name"] for r in rows]
    first_heldout = names.index("heldout")
    assert max(i for i, n in enumerate(names) if n.startswith("select")) < first_heldout
    shortlist_rows = [r for r in rows if r["name"] == "select_shortlist"]
    assert [r["shortlist"] for r in shortlist_rows] == [2, 8] and sum(
        r["chosen"] for r in shortlist_rows
    ) == 1
    assert shortlist_rows[-1]["picks_unlike_widest"] == 0
    sampling_rows = [r for r in rows if r["name"] == "select_sampling"]
    assert [(r["temperature"], r["top_p"]) for r in sampling_rows] == [(0.5, 0.9), (0.7, 0.9)]
    checkpoint_rows = [r for r in rows if r["name"] == "select_checkpoint"]
    assert [r["step"] for r in checkpoint_rows] == [20, 10]
    # per-family validation medians: one validation mesh per family here, so the overall median is
    # the median of the six family values, and every family is in every row
    for row in sampling_rows + checkpoint_rows:
        family_f1 = row["validation_family_single_draw_median_f1"]
        assert sorted(family_f1) == sorted(FAMILIES)
        assert np.median(list(family_f1.values())) == pytest.approx(
            row["validation_single_draw_median_f1"], abs=1e-5
        )
        assert sorted(row["validation_family_vertex_error_cells"]) == sorted(FAMILIES)
        assert all(v in (0.0, 1.0) for v in row["validation_family_same_triangle_count"].values())
    for row in shortlist_rows:
        family_f1 = row["validation_family_retrieval_median_f1"]
        assert sorted(family_f1) == sorted(FAMILIES)
        assert np.median(list(family_f1.values())) == pytest.approx(
            row["validation_retrieval_median_f1"], abs=1e-5
        )
    best_of_rows = [r for r in rows if r["name"] == "select_best_of"]
    assert [r["best_of"] for r in best_of_rows] == [1, 2]
    chosen = next(r for r in rows if r["name"] == "selection")
    best_sampling = max(sampling_rows, key=lambda r: r["validation_single_draw_median_f1"])
    assert chosen["temperature"] == best_sampling["temperature"] or (
        sampling_rows[0]["validation_single_draw_median_f1"]
        == sampling_rows[1]["validation_single_draw_median_f1"]
    )
    assert chosen["best_of"] in (1, 2) and chosen["checkpoint_step"] in (10, 20)
    # the widest listed shortlist is chosen only when nothing narrower matched it: not seen to flatten
    assert chosen["shortlist_converged"] == (chosen["retrieval_shortlist"] != 8)

    heldout = [r for r in rows if r["name"] == "heldout"]
    assert len(heldout) == 6 and len({r["family"] for r in heldout}) == 6
    for row in heldout:
        assert row["decoded"] and row["pred_faces"] > 0, row
        assert 0.0 <= row["model_f1"] <= 1.0 and 0.0 <= row["retrieval_f1"] <= 1.0
        # best of K: the kept draw is the one nearest to the input cloud
        assert len(row["draw_chamfers"]) == chosen["best_of"]
        chamfers = [np.inf if d is None else d for d in row["draw_chamfers"]]
        assert chamfers[row["picked_draw"]] == min(chamfers)
        if row["picked_draw"] == 0:
            assert row["single_f1"] == row["model_f1"]
            assert row["single_vertex_error_cells"] == row["model_vertex_error_cells"]
        assert row["model_vertex_error_cells"] >= 0 and row["single_vertex_error_cells"] >= 0
        assert isinstance(row["single_same_triangle_count"], bool)
    for family_row in (r for r in rows if r["name"] == "family"):
        flags = [r["single_same_triangle_count"] for r in heldout if r["family"] == family_row["family"]]
        assert family_row["single_draw_same_triangle_count"] == pytest.approx(np.mean(flags))
    summary = rows[-1]
    assert summary["name"] == "generalize_summary" and summary["decoded_fraction"] == 1.0
    assert summary["scored_split"] == "heldout" and summary["best_of"] == chosen["best_of"]
    assert summary["batch"] == 6 * chosen["best_of"] and summary["single_draw_median_f1"] is not None
    assert summary["final_step"] == 20 and summary["train_capped"] is False
    assert summary["train_malloc_hugepages"] is True
    for key in ("single_draw_diff_ci", "best_of_diff_ci"):
        low, high = summary[key]
        assert low <= high and -1 <= low and high <= 1
    # The eval split is validation: its loss must fall below where it started (the first eval,
    # at step 10). Deterministic for the seed.
    assert summary["eval_loss_split"] == "validation"
    assert summary["final_validation_loss"] < summary["first_validation_loss"] - 0.1, summary
    for key in ("model_median_f1", "retrieval_median_f1", "tokens_per_s_batch", "self_f1_min"):
        assert summary[key] is not None
    for picture in ("grid.png", "loss.png", "faces.png", "checkpoints.png"):
        assert (tmp_path / picture).stat().st_size > 0

    # The pictures again from the run's lines and files alone (nothing sampled or scored): the same
    # faces plot and loss curve byte for byte, a grid of the same size read back from the OBJ files.
    from PIL import Image

    from benchmarks.generalize.redraw import main as redraw

    lines = tmp_path / "run.jsonl"
    lines.write_text(done.stdout)
    again = tmp_path / "again"
    argv = ["--lines", str(lines), "--workdir", str(workdir), "--grid-per-family", "1"]
    argv += ["--grid", str(again / "grid.png"), "--faces-plot", str(again / "faces.png")]
    assert redraw([*argv, "--loss-plot", str(again / "loss.png")]) == 0
    for picture in ("faces.png", "loss.png"):
        assert (again / picture).read_bytes() == (tmp_path / picture).read_bytes(), picture
    assert Image.open(again / "grid.png").size == Image.open(tmp_path / "grid.png").size

    # The parameter sweep on the same workdir: one row per stratum of the torus's minor ratio at its
    # centre, labelled by what the splits draw from it, then the summary over the labels.
    cmd = [sys.executable, "-m", "benchmarks.generalize.sweep", "--workdir", str(workdir), "--draws", "1"]
    cmd += ["--fix", "major_segments=6", "--fix", "minor_segments=4", "--no-progress"]
    done = subprocess.run(cmd, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    sweep = [json.loads(line) for line in done.stdout.splitlines()]
    strata = [r for r in sweep if r["name"] == "param_sweep"]
    assert [r["stratum"] for r in strata] == list(range(16))
    assert [r["split"] for r in strata] == ["train", "heldout"] * 7 + ["train", "unused"]
    values = [r["value"] for r in strata]
    assert values == sorted(values) and 0.2 < values[0] and values[-1] < 0.5
    assert all(r["params"]["major_segments"] == 6 and r["params"]["minor_segments"] == 4 for r in strata)
    for r in strata:
        decoded = [e is not None for e in r["extent_error_cells"]]
        assert r["decoded_fraction"] == np.mean(decoded) and len(decoded) == 1
    assert sweep[-1]["name"] == "param_sweep_summary" and sweep[-1]["strata"] == 16
    assert set(sweep[-1]) >= {
        "train_strata_median_vertex_error_cells",
        "heldout_strata_median_extent_error_cells",
    }


def test_parameter_sweep_refuses_what_it_cannot_sweep_before_loading_anything(tmp_path, capsys):
    from benchmarks.generalize.sweep import main

    for argv, message in (
        (["--family", "teapot"], "known families"),
        (["--param", "major_segments"], "continuous parameters are minor_ratio"),
        (["--fix", "major_segments=99"], "outside [6, 10]"),
        (["--fix", "colour=3"], "NAME one of major_segments, minor_segments"),  # the family's order
        (["--fix", "major_segments=8.5"], "major_segments is a whole number"),  # refused, not truncated
        (["--fix", "minor_segments=five"], "'five' is not a number"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            main(["--workdir", str(tmp_path / "none"), *argv])
        assert exit_info.value.code == 2 and message in capsys.readouterr().err
    assert main(["--workdir", str(tmp_path / "none")]) == 2  # no checkpoint: one line, exit 2
    assert "error:" in capsys.readouterr().err


def test_redraw_refuses_a_run_it_cannot_draw_with_one_line(tmp_path, capsys):
    from benchmarks.generalize.redraw import main

    with pytest.raises(SystemExit) as exit_info:  # no picture asked for
        main(["--lines", str(tmp_path / "run.jsonl")])
    assert exit_info.value.code == 2 and "nothing to draw" in capsys.readouterr().err
    lines = tmp_path / "run.jsonl"
    lines.write_text(json.dumps({"name": "split_check"}) + "\n")
    assert main(["--lines", str(lines), "--faces-plot", str(tmp_path / "f.png")]) == 2
    assert "no scored-mesh rows" in capsys.readouterr().err
    row = {"name": "heldout", "index": 3, "family": "tube", "picked_draw": 0, "decoded": True}
    lines.write_text(json.dumps(row) + "\n")
    assert main(["--lines", str(lines), "--faces-plot", str(tmp_path / "f.png")]) == 2
    assert "run.jsonl:1: a scored-mesh row without gt_faces, model_f1" in capsys.readouterr().err
    row.update(gt_faces=32, model_f1=0.5, single_f1=0.4, retrieval_f1=0.3)
    lines.write_text(json.dumps(row) + "\n")
    argv = ["--lines", str(lines), "--workdir", str(tmp_path), "--grid", str(tmp_path / "g.png")]
    assert main(argv) == 2  # the OBJ files are not there: named, nothing drawn
    assert "heldout_eval/03_tube_gt.obj: missing" in capsys.readouterr().err
    assert not (tmp_path / "g.png").exists()


def test_sweep_extent_error_is_the_largest_bounding_box_side_difference_in_cells():
    from benchmarks.generalize.sweep import extent_error_cells, sweep_params

    gt = Mesh(np.array([[0, 0, 0], [1, 0, 0], [0, 0.5, 0], [0, 0, 0.25]], float), np.array([[0, 1, 2, 3]]))
    thicker = Mesh(gt.vertices * [1, 1, 1.04], gt.faces)  # z side 0.25 -> 0.26: 0.01 = 5.12 cells
    assert extent_error_cells(gt, gt) == 0.0
    assert extent_error_cells(thicker, gt) == pytest.approx(5.12, abs=1e-3)
    assert extent_error_cells(None, gt) is None
    rows = sweep_params("torus", "minor_ratio", {"major_segments": 8}, strata=2)
    assert [(s, label) for s, label, _ in rows] == [(0, "train"), (1, "heldout"), (2, "train"), (3, "unused")]
    assert [round(v["minor_ratio"], 4) for _, _, v in rows] == [0.2375, 0.3125, 0.3875, 0.4625]
    assert all(v["major_segments"] == 8 and v["minor_segments"] == 4 for _, _, v in rows)
