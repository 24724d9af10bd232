"""`python -m sato_jax.render`: mesh grids and loss curves as headless PNGs."""

import json

import numpy as np
import pytest
from PIL import Image

from sato_jax.eval.pictures import _polygons, island_colors, read_metrics_jsonl
from sato_jax.mesh import Mesh
from sato_jax.render import main

BOX_V = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]
BOX_Q = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]


def write_box(path, scale=(1.0, 1.0, 1.0)):
    """A quad box OBJ, one UV island per side."""
    lines = [f"v {x * scale[0]} {y * scale[1]} {z * scale[2]}" for x, y, z in BOX_V]
    for k, quad in enumerate(BOX_Q):
        lines += ["vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1"]
        lines.append("f " + " ".join(f"{v + 1}/{4 * k + c + 1}" for c, v in enumerate(quad)))
    path.write_text("\n".join(lines) + "\n")
    return path


def _pixels(path):
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.int32)


def test_rendered_png_has_the_grid_size_and_drawn_pixels(tmp_path):
    a, b = write_box(tmp_path / "a.obj"), write_box(tmp_path / "b.obj", scale=(1, 2, 1))
    out = tmp_path / "pics" / "grid.png"
    assert main([str(a), str(b), "--out", str(out), "--views", "front,iso", "--panel", "120"]) == 0
    pixels = _pixels(out)
    assert pixels.shape == (240, 240, 3)  # 2 views (rows) x 2 meshes (columns)
    non_background = np.any(pixels != 255, axis=2)
    assert non_background.mean() > 0.05
    # Both columns hold a drawing.
    assert non_background[:, :120].any() and non_background[:, 120:].any()


def test_island_colours_are_distinct_per_island_and_deterministic():
    colors = island_colors(np.array([4, 4, 9, 2]), 4)
    np.testing.assert_array_equal(colors[0], colors[1])
    assert len({tuple(c) for c in colors}) == 3
    np.testing.assert_array_equal(colors, island_colors(np.array([4, 4, 9, 2]), 4))
    assert np.all(island_colors(None, 3) == island_colors(None, 3)[0])


def test_quads_are_drawn_as_four_corner_polygons():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], dtype=float)
    faces = np.array([[0, 1, 2, 3], [1, 4, 2, -1]])
    polygons, normals = _polygons(v, faces)
    assert [len(p) for p in polygons] == [4, 3]
    np.testing.assert_allclose(np.abs(normals[:, 2]), 1.0)


def test_metrics_curve_png_and_skipped_lines_are_counted(tmp_path):
    lines = [json.dumps({"step": s, "loss": 5.0 / (s + 1)}) for s in range(20)]
    lines += [json.dumps({"step": 10, "eval_loss": 0.6}), "not json", json.dumps({"step": 3, "lr": 1e-4})]
    lines += [json.dumps({"step": 5, "loss": 9.0})]  # a resumed run re-logs step 5: last one wins
    (tmp_path / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    series, skipped = read_metrics_jsonl(tmp_path / "metrics.jsonl")
    assert series["loss"].shape == (20, 2) and series["eval_loss"].tolist() == [[10.0, 0.6]]
    assert skipped == 2
    assert series["loss"][5].tolist() == [5.0, 9.0] and np.all(np.diff(series["loss"][:, 0]) > 0)
    assert main(["--metrics", str(tmp_path)]) == 0
    pixels = _pixels(tmp_path / "loss.png")
    assert pixels.shape == (500, 800, 3) and np.any(pixels != 255)


def test_missing_metrics_or_mesh_file_is_an_error_not_a_crash(tmp_path, capsys):
    assert main(["--metrics", str(tmp_path)]) == 2
    assert "no metrics.jsonl" in capsys.readouterr().err
    (tmp_path / "bad.obj").write_text("f 1 2 3\n")
    assert main([str(tmp_path / "bad.obj"), "--out", str(tmp_path / "x.png")]) == 2
    assert "bad.obj" in capsys.readouterr().err


def test_unknown_view_is_a_usage_error(tmp_path):
    a = write_box(tmp_path / "a.obj")
    with pytest.raises(SystemExit):
        main([str(a), "--out", str(tmp_path / "x.png"), "--views", "sideways"])


def test_empty_mesh_panel_is_drawn_without_error(tmp_path):
    from sato_jax.eval.pictures import mesh_grid, save_png

    empty = Mesh(np.zeros((0, 3)), np.zeros((0, 4), dtype=np.int64))
    out = save_png(mesh_grid([empty], ["empty"], ["iso"], panel_px=100), tmp_path / "e.png")
    assert _pixels(out).shape == (100, 100, 3)


def _generated_box(path):
    """The box as generate writes it (islands as ids, packed vt), by suffix."""
    from sato_jax.mesh import write_mesh

    return write_mesh(
        path, Mesh(np.array(BOX_V, float), np.array(BOX_Q, np.int64), np.array([0, 0, 1, 1, 2, 2]))
    )


@pytest.mark.parametrize("suffix", [".obj", ".glb", ".ply"])
def test_generated_files_are_coloured_by_their_written_islands(tmp_path, suffix):
    from sato_jax.render import load_for_render

    mesh = load_for_render(_generated_box(tmp_path / f"gen{suffix}"))
    assert mesh.face_island is not None and mesh.island_source == "ids"
    colours = island_colors(mesh.face_island, mesh.num_faces)
    assert len(np.unique(colours, axis=0)) == 3


def test_uv_flag_puts_checker_and_uv_layout_beside_each_mesh(tmp_path):
    gen, artist = _generated_box(tmp_path / "gen.glb"), write_box(tmp_path / "artist.obj")
    out = tmp_path / "uv.png"
    assert main([str(gen), str(artist), "--uv", "--views", "iso", "--panel", "100", "--out", str(out)]) == 0
    pixels = _pixels(out)
    assert pixels.shape == (200, 300, 3)  # one row per mesh: iso, checker, uv layout
    drawn = np.any(pixels != 255, axis=2)
    for r in range(2):
        for c in range(3):
            assert drawn[r * 100 + 10 : r * 100 + 90, c * 100 + 10 : c * 100 + 90].mean() > 0.02, (r, c)


def test_checker_triangles_follow_the_uvs():
    from sato_jax.eval.pictures import checker_triangles, mesh_uvs

    # One unit quad with UVs spanning [0, 1]^2: a 2 x 2 checkerboard splits it in halves.
    mesh = Mesh(
        np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float),
        np.array([[0, 1, 2, 3]]),
        np.array([0]),
        uvs=np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float),
        faces_uv=np.array([[0, 1, 2, 3]]),
    )
    uvs, _ = mesh_uvs(mesh)
    assert np.array_equal(uvs, mesh.uvs)  # the mesh's own UVs are used when present
    corners, checker, face = checker_triangles(mesh, cells=2)
    assert len(corners) == len(checker) == len(face) and (face == 0).all()
    centre = corners.mean(axis=1)[:, :2]
    want = (np.floor(centre * 2).sum(axis=1) % 2).astype(int)
    assert np.array_equal(checker, want) and 0.3 < checker.mean() < 0.7
