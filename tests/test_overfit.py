"""Shortened end-to-end overfit run (issue #7): train → sample → decode → evaluate, one mesh.

The full proof is ``python -m benchmarks.overfit`` (configs/overfit.yaml, 4 meshes × 4 rotations);
this test runs the same script with a smaller model, one mesh, one rotation evaluated and few
steps, so it proves that the stages connect, not the 95 % reconstruction.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from benchmarks.overfit import face_keys, face_match, quad_fraction

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]

# Starting loss is ln(4803 real ids) ≈ 8.5; a model that learned nothing beyond token frequencies
# stays above ~5. Measured at 9eefe3d: 40 steps reach 2.51 on this config (9.03 at step 1).
LOSS_BOUND = 4.0
SHORT_RUN = [
    "train.steps=40",
    "train.batch_size=2",
    "train.lr=3e-3",
    "train.warmup_steps=10",
    "train.log_every=10",
    "data.procedural.num_meshes=1",
    # The shortest mesh of the config's kind: a 100-quad UV sphere, 602 tokens (the benchmark's first
    # mesh, an extrusion, is 707 in a 1,024-token window), so the window is 640.
    "data.procedural.families=[uv_sphere]",
    "data.window=640",
    "model.window=640",
    "data.num_points=512",
    "model.width=64",
    "model.levels=[1,1,1]",
    "model.encoder.width=64",
    "model.encoder.num_latents=32",
]


def test_face_keys_ignore_start_corner_and_winding():
    cells = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    quad = np.array([[0, 1, 2, 3]])
    key = face_keys(cells, quad)
    assert face_keys(cells, np.roll(quad, 2, axis=1)) == key
    assert face_keys(cells, quad[:, ::-1]) == key
    # A different cyclic order (a bow-tie) is a different polygon.
    assert face_keys(cells, quad[:, [0, 2, 1, 3]]) != key


def test_face_match_counts_recall_and_precision():
    cells = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [5, 5, 5]])
    gt = face_keys(cells, np.array([[0, 1, 2, -1], [0, 2, 3, -1]]))
    pred = face_keys(cells, np.array([[2, 1, 0, -1], [0, 2, 4, -1]]))
    assert face_match(pred, gt) == (0.5, 0.5)
    assert face_match(set(), gt) == (0.0, 0.0)
    assert quad_fraction(np.array([[0, 1, 2, 3], [0, 1, 2, -1]])) == 0.5


@pytest.mark.slow
def test_short_overfit_run_lowers_loss_and_samples_a_nonempty_mesh(tmp_path):
    workdir = tmp_path / "run"
    cmd = [sys.executable, "-m", "benchmarks.overfit", "--workdir", str(workdir), "--no-progress"]
    for item in SHORT_RUN:
        cmd += ["--set", item]
    cmd += ["--meshes", "1", "--rotations", "0", "--eval-points", "20000"]
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    done = subprocess.run(cmd, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]

    records = [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]
    losses = [r["loss"] for r in records if "loss" in r]
    assert losses[0] > 7.0  # starts near ln(vocab): the bound below is a real decrease
    assert losses[-1] < LOSS_BOUND, losses

    rows = [json.loads(line) for line in done.stdout.splitlines()]
    pairs = [r for r in rows if r["name"] == "pair"]
    assert {(r["mesh"], r["rotation"], r["mode"]) for r in pairs} == {(0, 0, "tri"), (0, 0, "quad")}
    for row in pairs:
        assert row["pred_faces"] > 0, row
        assert pathlib.Path(row["pred_path"]).is_file()
        assert 0.0 <= row["exact_face_match"] <= 1.0 and row["cd"] is not None
    summary = rows[-1]
    assert summary["name"] == "summary" and summary["pairs"] == 1
    assert summary["final_step"] == 40
