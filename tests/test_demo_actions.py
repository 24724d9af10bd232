"""The demo page's actions without a browser: the CLIs' code paths, the files they write, bad uploads."""

from __future__ import annotations

import copy
import dataclasses
import json
import re
import struct
import subprocess
import sys
import threading
import types

import numpy as np
import pytest
import trimesh
from test_generate import save_workdir

from sato_jax.data.procedural import generate as procedural_mesh
from sato_jax.demo import actions, views
from sato_jax.generate import Sample, Samples
from sato_jax.mesh import Mesh, load_mesh, write_mesh

BUDGET = 60


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """A random-weight tiny checkpoint (test_generate's), loaded as the server loads it."""
    path = tmp_path_factory.mktemp("run")
    save_workdir(str(path))
    return actions.load_model(str(path))


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    """A procedural quad box with 6 UV islands, as an OBJ (g island_K + vt)."""
    path = tmp_path_factory.mktemp("in") / "box.obj"
    write_mesh(path, procedural_mesh("rounded_box", 0))
    return path


def glb_json(path) -> dict:
    """The JSON chunk of a GLB file."""
    data = path.read_bytes()
    (length,) = struct.unpack_from("<I", data, 12)
    return json.loads(data[20 : 20 + length])


def test_generate_writes_the_obj_glb_views_uv_picture_and_metrics_and_says_when_it_compiles(
    model, box, tmp_path
):
    calls = []
    options = actions.GenerateOptions(mode="quad", uv=True, max_tokens=BUDGET, seed=1)
    got = actions.run_generate(
        model, box, options, tmp_path / "a", progress=lambda f, t: calls.append((f, t))
    )
    assert calls[0] == (0.0, calls[0][1]) and calls[0][1].startswith("compiling the sampler")
    assert any(re.fullmatch(rf"generating: \d+ / {BUDGET} tokens, \d+ tokens/s", t) for _, t in calls)
    text = got.obj.read_text()
    assert got.faces > 0 and "\nvt " in text and re.search(r"\nf \d+/\d+ ", text)
    assert "generated 1 sequence(s)" in got.message and f"{got.obj.name}: {got.faces} faces" in got.message
    attributes = glb_json(got.glb)["meshes"][0]["primitives"][0]["attributes"]
    assert "TEXCOORD_0" in attributes and "_ISLAND" in attributes
    assert "COLOR_0" in glb_json(got.output_view)["meshes"][0]["primitives"][0]["attributes"]
    assert got.uv_picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and got.input_view.is_file()
    assert got.metrics["error"] is None and all(np.isfinite(got.metrics[k]) for k in actions.METRIC_KEYS)
    assert "| CD | HD | NC | F1 |" in actions.metrics_table(got.metrics)
    again = []
    actions.run_generate(model, box, options, tmp_path / "b", progress=lambda f, t: again.append(t))
    assert again[0] == "starting"  # the same setting is compiled already


def test_stop_ends_the_sampling_and_keeps_the_tokens_made(model, box, tmp_path):
    stop = threading.Event()
    stop.set()  # pressed before the first chunk came back: the run ends after it
    options = actions.GenerateOptions(max_tokens=2 * actions.CHUNK_TOKENS + 40, seed=2)
    got = actions.run_generate(model, box, options, tmp_path, stop=stop)
    assert got.stopped and "stopped: kept what was made so far" in got.message
    assert 1 < got.tokens <= 1 + actions.CHUNK_TOKENS and got.obj.is_file()


def test_a_point_cloud_without_normals_is_one_warning_and_still_generates_without_metrics(model, tmp_path):
    cloud = tmp_path / "cloud.ply"
    trimesh.points.PointCloud(np.random.default_rng(0).normal(size=(300, 3))).export(cloud)
    warnings = []
    options = actions.GenerateOptions(uv=True, max_tokens=BUDGET)  # the first test's sampler program
    got = actions.run_generate(model, cloud, options, tmp_path / "out", warn=warnings.append)
    assert len(warnings) == 1 and "has no normals" in warnings[0]
    assert got.metrics is None and "point cloud" in actions.metrics_table(None)
    drawn = trimesh.load(got.input_view, force="mesh")
    assert len(drawn.faces) == 4 * model.cfg.data.num_points  # a tetrahedron per condition point


def test_bad_uploads_are_one_line_naming_the_file_and_what_is_wrong(model, box, tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    (tmp_path / "empty.obj").write_bytes(b"")
    (tmp_path / "junk.obj").write_text("this is not a mesh\n")
    np.save(tmp_path / "xyz.npy", np.zeros((40, 3)))
    small = dataclasses.replace(model, cfg=copy.deepcopy(model.cfg))
    small.cfg.data.filters.max_faces = 100
    cases = [
        (model, None, "no file: upload a mesh or a point cloud first"),
        (model, tmp_path / "notes.txt", r"notes.txt: unsupported file type '.txt' \(supported: .glb, "),
        (model, tmp_path / "empty.obj", "empty.obj: the file is empty"),
        (model, tmp_path / "junk.obj", "junk.obj: .*no faces"),
        (model, tmp_path / "xyz.npy", r"xyz.npy: expected a numeric \[P, 6\] array"),
        (
            small,
            box,
            r"box.obj: \d+ triangles, past the model's face limit of 100 \(data.filters.max_faces\)",
        ),
    ]
    for who, path, message in cases:
        with pytest.raises(actions.DemoInputError, match=message) as err:
            actions.run_generate(who, path, actions.GenerateOptions(max_tokens=BUDGET), tmp_path / "o")
        assert "\n" not in str(err.value) and str(tmp_path) not in str(err.value)
    with pytest.raises(actions.DemoInputError, match="best of K must be >= 1"):
        actions.run_generate(model, box, actions.GenerateOptions(best_of=0), tmp_path / "o")
    for seed in (-1, 2**32):  # NumPy's error for -1; 2^32 would have drawn seed 0's tokens
        with pytest.raises(actions.DemoInputError, match=r"seed must be in \[0, 2\^32\)"):
            actions.run_generate(model, box, actions.GenerateOptions(seed=seed), tmp_path / "o")


def test_an_empty_generated_mesh_still_gives_the_obj_and_a_message_saying_so(
    model, box, tmp_path, monkeypatch
):
    empty = Mesh(np.zeros((0, 3)), np.zeros((0, 4), np.int64), np.zeros(0, np.int64))
    decoded = types.SimpleNamespace(tokens_discarded=0)
    result = types.SimpleNamespace(generated_tokens=3, seconds=0.1, compile_seconds=0.0)
    fake = Samples([Sample(empty, np.array([1, 2, 3]), decoded, row=0)], result, draws=1)
    monkeypatch.setattr(actions.generate_cli, "sample_meshes", lambda *a, **k: fake)
    got = actions.run_generate(model, box, actions.GenerateOptions(max_tokens=BUDGET), tmp_path)
    assert got.obj.is_file() and got.faces == 0 and got.glb is None and got.output_view is None
    assert got.message.startswith("the generated mesh is empty (no faces)")


def test_tokenize_gives_the_cli_row_in_tri_and_quad_mode_and_a_strips_picture(model, box, tmp_path):
    got = actions.run_tokenize(model.cfg, box, tmp_path)
    tri, quad = got.rows
    assert (tri["mode"], quad["mode"]) == ("tri", "quad")
    assert tri["islands"] == quad["islands"] == 6 and tri["roundtrip"] and quad["roundtrip"]
    assert quad["tokens"] < tri["tokens"] and tri["comp_rate"] == pytest.approx(
        tri["tokens"] / (9 * tri["faces"])
    )
    table = actions.tokenize_table(got.rows)
    assert [row[0] for row in table] == ["tri", "quad"] and len(table[0]) == len(actions.TOKENIZE_COLUMNS)
    assert got.picture.read_bytes()[:4] == b"\x89PNG"
    np.save(tmp_path / "cloud.npy", np.zeros((10, 6)))
    with pytest.raises(actions.DemoInputError, match="cloud.npy: the Tokenize tab needs a mesh"):
        actions.run_tokenize(model.cfg, tmp_path / "cloud.npy", tmp_path)


def test_island_view_colours_each_island_and_cloud_view_draws_a_tetrahedron_per_point(tmp_path):
    mesh = procedural_mesh("rounded_box", 0)
    shown = trimesh.load(views.island_view(mesh, tmp_path / "m.glb"), force="mesh")
    colours = np.unique(np.asarray(shown.visual.vertex_colors)[:, :3], axis=0)
    assert len(colours) == len(np.unique(mesh.face_island)) == 6
    assert len(shown.faces) == len(mesh.triangles())
    back = load_mesh(views.cloud_view(np.zeros((5, 6)), tmp_path / "c.glb"))
    assert back.num_faces == 20 and np.abs(back.vertices).max() < views.POINT_SIZE


def test_the_package_imports_without_gradio_and_the_cli_says_how_to_install_it():
    code = (
        "import sys; sys.modules['gradio'] = None\n"  # an import of gradio now raises ImportError
        "import sato_jax, sato_jax.demo.actions, sato_jax.demo.app\n"
        "from sato_jax.demo.__main__ import main\n"
        "sys.exit(main(['--checkpoint', 'nowhere']))"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip() == (
        "error: the demo needs gradio, which is not installed: pip install -r requirements-demo.txt"
    )


@pytest.mark.parametrize("port", ["0", "99999"])
def test_a_port_outside_the_tcp_range_is_refused_before_the_model_loads(port, capsys):
    from sato_jax.demo.__main__ import main

    with pytest.raises(SystemExit) as exit_:
        main(["--checkpoint", "nowhere", "--port", port])  # "nowhere" would fail later, at the load
    assert exit_.value.code == 2
    assert f"--port must be in [1, 65535], got {port}" in capsys.readouterr().err
