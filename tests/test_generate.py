"""``python -m sato_jax.generate``: checkpoint → point cloud → sampled meshes on disk, clear errors."""

from __future__ import annotations

import os
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from tiny_model import TINY_MODEL, random_params

from sato_jax import generate as generate_cli
from sato_jax.config import dump_config, load_config
from sato_jax.data.procedural import generate as procedural_mesh
from sato_jax.mesh import Mesh, load_mesh, write_mesh
from sato_jax.sampling.checkpoint import InferenceCheckpointError, load_params_for_inference
from sato_jax.training import checkpointing

TINY = TINY_MODEL + ["data.num_points=256"]
# The sampling tests share two program signatures, each compiled once (the sampler's memo in this
# process, the persistent cache across workers): 3 rows with UV markers, and 1 row, both with a
# 60-token budget. ONE_ROW's is also the program of test_cli_errors' generate subprocess (same
# checkpoint config, cloud size, budget and chunk), which then loads it from the persistent cache.
ONE_ROW = ["--max-tokens", "60", "--chunk-tokens", "8", "--no-progress", "--fast-compile"]


def save_workdir(path, overrides=()):
    cfg = load_config("configs/tiny.yaml", TINY + list(overrides))
    params = random_params(cfg.model)
    os.makedirs(path, exist_ok=True)
    dump_config(cfg, os.path.join(path, "config.yaml"))
    checkpoint_dir = cfg.checkpoint.dir or os.path.join(path, "checkpoints")  # as train places them
    manager = checkpointing.make_checkpoint_manager(checkpoint_dir, cfg.checkpoint)
    checkpointing.save_checkpoint(manager, 7, {"params": params, "step": jnp.asarray(7)}, None)
    manager.wait_until_finished()
    return cfg, params


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    path = tmp_path_factory.mktemp("run")
    cfg, params = save_workdir(str(path))
    return path, cfg, params


@pytest.fixture(scope="module")
def input_mesh(tmp_path_factory):
    path = tmp_path_factory.mktemp("in") / "box.obj"
    write_mesh(path, procedural_mesh("rounded_box", 0))
    return path


def test_load_params_for_inference_restores_the_saved_params(workdir):
    path, cfg, params = workdir
    got_cfg, got = load_params_for_inference(str(path))
    assert got_cfg.model == cfg.model
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(got)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_cli_writes_obj_samples_with_island_groups_and_quads(workdir, input_mesh, tmp_path, capsys):
    out = tmp_path / "gen.obj"
    argv = ["--checkpoint", str(workdir[0]), "--input", str(input_mesh), "--out", str(out), "--mode", "quad"]
    argv += [
        "--uv",
        "--num-samples",
        "3",
        "--max-tokens",
        "60",
        "--seed",
        "1",
        "--no-progress",
        "--fast-compile",
    ]
    assert generate_cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert re.search(r"generated 3 sequence\(s\): \d+ tokens in [\d.]+ s = [\d.]+ tokens/s", printed)
    for i in range(3):
        path = tmp_path / f"gen_{i}.obj"
        text = path.read_text()
        faces = int(re.search(rf"{re.escape(str(path))}: (\d+) faces", printed).group(1))
        assert f"{path}:" in printed and ", 0 discarded" in printed
        lines = text.splitlines()
        assert sum(line.startswith("f ") for line in lines) == faces > 0
        assert any(line.startswith("f ") and len(line.split()) == 5 for line in lines)  # quads kept
        groups = [int(line.split("_")[1]) for line in lines if line.startswith("g island_")]
        assert groups == sorted(groups) and groups[0] == 0
        mesh = load_mesh(path)
        assert mesh.num_faces == faces and np.abs(mesh.vertices).max() <= 0.5


def test_cli_reads_npy_points_and_writes_glb(workdir, tmp_path, capsys):
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(300, 3))
    cloud = np.concatenate([xyz, xyz / np.linalg.norm(xyz, axis=1, keepdims=True)], axis=1)
    np.save(tmp_path / "cloud.npy", cloud)
    out = tmp_path / "gen.glb"
    argv = ["--checkpoint", str(workdir[0]), "--input", str(tmp_path / "cloud.npy"), "--out", str(out)]
    assert generate_cli.main(argv + ONE_ROW) == 0
    faces = int(re.search(r"(\d+) faces", capsys.readouterr().out).group(1))
    assert load_mesh(out).num_faces == faces > 0  # tri mode (the config's): one GLB triangle per face


def test_best_of_keeps_the_draw_nearest_to_the_input_cloud_out_of_the_same_rows(
    workdir, input_mesh, tmp_path, capsys
):
    from sato_jax.sampling.condition import load_condition_points
    from sato_jax.sampling.rerank import pick_nearest

    common = ["--checkpoint", str(workdir[0]), "--input", str(input_mesh), "--max-tokens", "60"]
    common += ["--seed", "2", "--uv", "--no-progress", "--fast-compile"]
    # --num-samples 3 samples the very rows --best-of 3 draws from (row c = draw c; same batch).
    assert generate_cli.main(common + ["--out", str(tmp_path / "all.obj"), "--num-samples", "3"]) == 0
    capsys.readouterr()
    assert generate_cli.main(common + ["--out", str(tmp_path / "best.obj"), "--best-of", "3"]) == 0
    printed = capsys.readouterr().out
    assert "generated 3 sequence(s)" in printed
    draw = int(re.search(r"best of 3: draw (\d)", printed).group(1))
    assert not (tmp_path / "best_0.obj").exists()  # one mesh written
    points = load_condition_points(input_mesh, workdir[1].data.num_points, seed=2)
    drawn = [load_mesh(tmp_path / f"all_{c}.obj") for c in range(3)]
    drawn = [m if m.num_faces else None for m in drawn]
    want, _ = pick_nearest(points[:, :3], drawn, seed=2)
    assert draw == want
    best = load_mesh(tmp_path / "best.obj")
    np.testing.assert_array_equal(best.faces, drawn[draw].faces)
    np.testing.assert_allclose(best.vertices, drawn[draw].vertices, atol=1e-6)
    assert generate_cli.main(common + ["--out", str(tmp_path / "x.obj"), "--best-of", "0"]) == 2
    assert "--best-of must be >= 1, got 0" in capsys.readouterr().err


def test_glb_and_obj_writers_round_trip_through_the_loader(tmp_path):
    vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.5], [0, 1, 0.25]], np.float64)
    mesh = Mesh(vertices, np.array([[0, 1, 2, 3]]), np.array([0]))
    for suffix in (".obj", ".glb", ".ply"):
        back = load_mesh(write_mesh(tmp_path / f"m{suffix}", mesh))
        np.testing.assert_allclose(back.vertices, vertices, atol=1e-6)  # Z-up kept through glTF's Y-up
        assert back.num_faces == (1 if suffix == ".obj" else 2)


def test_cli_errors_name_the_problem(workdir, input_mesh, tmp_path, capsys):
    path = str(workdir[0])
    bad_cfg = tmp_path / "other"
    save_workdir(str(bad_cfg))
    data = yaml.safe_load((bad_cfg / "config.yaml").read_text())
    data["model"]["width"] = 64
    (bad_cfg / "config.yaml").write_text(yaml.safe_dump(data))
    empty = tmp_path / "empty"
    empty.mkdir()
    (tmp_path / "bad.npy").write_bytes(b"not numpy")
    np.save(tmp_path / "xyz.npy", np.zeros((40, 3)))
    cases = [
        (["--checkpoint", str(tmp_path / "nope"), "--input", str(input_mesh)], "does not exist"),
        (["--checkpoint", str(input_mesh), "--input", str(input_mesh)], "is a file, not a training workdir"),
        (["--checkpoint", path, "--input", str(tmp_path)], "a directory, not a file"),
        (["--checkpoint", str(empty), "--input", str(input_mesh)], "no config.yaml"),
        (["--checkpoint", str(bad_cfg), "--input", str(input_mesh)], "does not match|could not restore"),
        (["--checkpoint", path, "--input", str(tmp_path / "missing.obj")], "no such file"),
        (["--checkpoint", path, "--input", str(tmp_path / "bad.npy")], "not a readable .npy"),
        (["--checkpoint", path, "--input", str(tmp_path / "xyz.npy")], r"\[P, 6\]"),
        (["--checkpoint", path, "--input", str(input_mesh), "--step", "3"], "no checkpoint for step 3"),
        (
            ["--checkpoint", path, "--input", str(input_mesh), "--chunk-tokens", "0"],
            "--chunk-tokens must be >= 1",
        ),
        (
            ["--checkpoint", path, "--input", str(input_mesh), "--num-points", "0"],
            "--num-points must be >= 1",
        ),
    ]
    for argv, message in cases:
        assert generate_cli.main(argv + ["--out", str(tmp_path / "o.obj")]) == 2
        assert re.search(message, capsys.readouterr().err), argv
    assert generate_cli.main(["--checkpoint", path, "--input", str(input_mesh), "--out", "x.stl"]) == 2
    assert "unsupported output type" in capsys.readouterr().err
    with pytest.raises(InferenceCheckpointError, match="no complete checkpoint"):
        os.makedirs(empty / "checkpoints")
        (empty / "config.yaml").write_text((workdir[0] / "config.yaml").read_text())
        load_params_for_inference(str(empty))


def test_bad_sampling_flags_and_output_names_are_refused_as_flags_before_the_checkpoint_loads(
    input_mesh, tmp_path, capsys
):
    # The checkpoint does not exist: each error below is said before anything is loaded.
    base = ["--checkpoint", str(tmp_path / "nowhere"), "--input", str(input_mesh)]
    (tmp_path / "g_1.obj").mkdir()  # the second of --num-samples 2's files is a folder
    cases = [
        (["--temperature", "-1"], "--temperature -1.0: temperature must be >= 0"),
        (["--temperature", "nan"], "--temperature nan: temperature must be finite"),
        (["--temperature", "inf"], "--temperature inf: temperature must be finite"),  # was said after loading
        (
            ["--max-tokens", "3000000000"],
            "--max-tokens 3000000000: max_tokens must be below 2\\^31",
        ),  # OverflowError
        (["--top-p", "2"], r"--top-p 2.0: top_p must lie in \(0, 1\]"),
        (["--top-k", "-3"], "--top-k -3: top_k must be >= 0"),
        (["--max-tokens", "-1"], "--max-tokens -1: max_tokens must be >= 0"),
        (["--seed", "-1"], r"--seed must be in \[0, 2\^32\), got -1"),
        (["--seed", str(2**32)], "--seed must be in"),  # jax.random.key(2**32) repeats seed 0's tokens
        (["--num-samples", "2"], "--out .*g_1.obj: .*g_1.obj is a directory"),
    ]
    for extra, message in cases:
        assert generate_cli.main([*base, "--out", str(tmp_path / "g.obj"), *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and re.search(message, err), (extra, err)


def test_a_run_saved_with_two_windows_samples_with_the_trained_one_and_says_so(tmp_path, capsys):
    # Before data.window and model.window were one setting, --set data.window=N saved both values.
    run = tmp_path / "run"
    save_workdir(str(run))
    saved = yaml.safe_load((run / "config.yaml").read_text())
    saved["model"]["window"] = saved["data"]["window"] * 2
    (run / "config.yaml").write_text(yaml.safe_dump(saved))
    cfg, _ = load_params_for_inference(str(run))
    assert cfg.model.window == cfg.data.window == saved["data"]["window"]
    err = capsys.readouterr().err
    assert (
        "differs from data.window" in err and f"sampling with the trained windows, {cfg.data.window}" in err
    )


def test_max_tokens_0_means_the_data_filters_budget_as_in_the_config(workdir):
    cfg = workdir[1]
    derived = generate_cli.resolve_settings(cfg, max_tokens=0).max_tokens
    assert derived == generate_cli.resolve_settings(cfg).max_tokens > 1000  # tiny's sampling.max_tokens is 0
    assert generate_cli.resolve_settings(cfg, max_tokens=60).max_tokens == 60


def test_a_checkpoint_with_non_finite_params_is_one_line_naming_it_damaged(tmp_path, capsys, input_mesh):
    # Bytes damaged on disk can restore as numbers (no read error): NaN / 3e38 params that sample a
    # degenerate mesh with exit 0. The trainer never saves a non-finite value (its NaN guard).
    run = tmp_path / "run"
    cfg = load_config("configs/tiny.yaml", TINY)
    params = random_params(cfg.model)
    leaf_path, leaf = jax.tree_util.tree_leaves_with_path(params)[3]
    params = jax.tree_util.tree_map_with_path(
        lambda p, x: x.at[0].set(jnp.nan) if p == leaf_path else x, params
    )
    os.makedirs(run)
    dump_config(cfg, os.path.join(run, "config.yaml"))
    manager = checkpointing.make_checkpoint_manager(str(run / "checkpoints"), cfg.checkpoint)
    checkpointing.save_checkpoint(manager, 5, {"params": params, "step": jnp.asarray(5)}, None)
    manager.wait_until_finished()
    argv = ["--checkpoint", str(run), "--input", str(input_mesh), "--out", str(tmp_path / "g.obj")]
    assert generate_cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "damaged checkpoint" in err and "non-finite values in 1 parameter arrays" in err, err
    assert jax.tree_util.keystr(leaf_path) in err and not (tmp_path / "g.obj").exists()


def test_a_failed_write_is_one_error_line_and_an_empty_mesh_a_warning(
    workdir, input_mesh, tmp_path, capsys, monkeypatch
):
    argv = ["--checkpoint", str(workdir[0]), "--input", str(input_mesh), "--out", str(tmp_path / "g.obj")]
    argv += ONE_ROW
    real_write = generate_cli.write_mesh

    def disk_full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(generate_cli, "write_mesh", disk_full)
    assert generate_cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: --out {tmp_path / 'g.obj'}: cannot write it (No space left on device)", err
    monkeypatch.setattr(generate_cli, "write_mesh", real_write)
    # Six tokens and no grammar: a random model draws no complete face (written, and said so).
    assert generate_cli.main([*argv[:-6], "--max-tokens", "6", "--no-grammar", *argv[-4:]]) == 0
    captured = capsys.readouterr()
    assert f"warning: {tmp_path / 'g.obj'}: no faces" in captured.err, captured


def test_checkpoints_written_to_checkpoint_dir_are_found_from_the_workdir(tmp_path):
    elsewhere = tmp_path / "bucket" / "ck"
    cfg, params = save_workdir(str(tmp_path / "run"), [f"checkpoint.dir={elsewhere}"])
    assert not (tmp_path / "run" / "checkpoints").exists()
    _, got = load_params_for_inference(str(tmp_path / "run"))
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    _, by_step = load_params_for_inference(str(tmp_path / "run"), step=7)
    assert jax.tree.structure(by_step) == jax.tree.structure(params)


def test_help_explains_every_flag(capsys):
    with pytest.raises(SystemExit):
        generate_cli.main(["--help"])
    text = capsys.readouterr().out
    for flag in (
        "--checkpoint",
        "--input",
        "--out",
        "--mode",
        "--num-samples",
        "--best-of",
        "--temperature",
        "--top-p",
        "--top-k",
        "--seed",
        "--max-tokens",
        "--uv",
        "--window",
        "--grammar",
        "--no-grammar",
        "--fast-compile",
    ):
        assert flag in text
    flat = " ".join(text.split())
    assert "ceil(model.window / (k1...kd))" in flat and "discard-only" in flat
    assert "sampling.max_tokens" in flat and "data.filters.max_faces" in flat
    assert "nearest to the input point cloud" in flat


def test_window_flag_parses_to_per_depth_windows():
    shortening = [3, 3]
    assert generate_cli.parse_window(None, shortening) == "model"
    assert generate_cli.parse_window("4096", shortening) == (4096, 1366, 456)
    assert generate_cli.parse_window("0", shortening) is None
    assert generate_cli.parse_window("100,20,0", shortening) == (100, 20, None)
    for bad, match in (("1,2", "3 depths"), ("x", "integer"), ("-4", ">= 0")):
        with pytest.raises(ValueError, match=match):
            generate_cli.parse_window(bad, shortening)


def test_budget_from_the_sampling_section_and_rows_that_hit_it_are_reported(input_mesh, tmp_path, capsys):
    run = tmp_path / "run"
    save_workdir(str(run), ["sampling.max_tokens=30", "sampling.temperature=1.0", "sampling.grammar=false"])
    argv = ["--checkpoint", str(run), "--input", str(input_mesh), "--out", str(tmp_path / "g.obj")]
    argv += ["--num-samples", "2", "--no-progress", "--fast-compile"]
    assert generate_cli.main(argv) == 0  # no --max-tokens: the config's 30; --no-grammar from the config
    captured = capsys.readouterr()
    printed = captured.out
    rows = re.findall(r"g_\d\.obj: .*", printed)
    assert len(rows) == 2
    # A random model without the grammar (EOS drawn with p ~ 1/4864 per token): both rows run to 30.
    assert all("31 tokens (no EOS: hit the token budget of 30)" in row for row in rows), rows
    assert "warning: 2 of 2 sequence(s) hit the token budget of 30" in captured.err  # stderr, as all warnings
    assert generate_cli.main(argv + ["--grammar", "--max-tokens", "8"]) == 0
    printed = capsys.readouterr().out
    assert printed.count("(hit the token budget of 8: the grammar forced EOS), 0 discarded") == 2, printed
    assert generate_cli.main(argv + ["--window", "1,2,3"]) == 2
    assert "--window 1,2,3: the model has 2 depths, got 3 windows" in capsys.readouterr().err


@pytest.mark.parametrize("suffix", [".glb", ".obj"])
def test_cli_quad_mode_output_carries_uvs_and_never_claims_quads_a_glb_lacks(
    workdir, input_mesh, tmp_path, capsys, suffix
):
    out = tmp_path / f"quad{suffix}"
    argv = ["--checkpoint", str(workdir[0]), "--input", str(input_mesh), "--out", str(out), "--mode", "quad"]
    assert generate_cli.main(argv + ONE_ROW) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith(f"{out}:"))
    faces, tri, quad = map(int, re.search(r": (\d+) faces \((\d+) tri, (\d+) quad", line).groups())
    back = load_mesh(out, uvs=True)
    assert back.num_faces == faces == tri + quad
    assert int(back.is_quad().sum()) == quad
    if suffix == ".glb":
        assert quad == 0
    assert "(UVs)" in line and back.uvs is not None and back.island_source == "ids"
    assert back.uvs.min() >= -1e-6 and back.uvs.max() <= 1 + 1e-6
