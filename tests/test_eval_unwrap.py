"""Per-island unwrapping (LSCM, xatlas), chart bookkeeping and the OBJ-with-vt writer."""

import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from conftest import REPO_ROOT

from sato_jax.eval.unwrap import bpy_available, unwrap, unwrap_distortion, write_uv_obj
from sato_jax.mesh import Mesh
from sato_jax.mesh.uv import lscm_chart, shelf_pack


def _quad_grid(n: int = 5, bend: float = 0.0) -> Mesh:
    """n x n quads on the unit square; bend > 0 rolls it onto a cylinder of that curvature."""
    g = np.linspace(0.0, 1.0, n + 1)
    x, y = np.meshgrid(g, g, indexing="ij")
    x, y = x.ravel(), y.ravel()
    if bend > 0:
        v = np.stack([np.sin(x * bend) / bend, y, (1 - np.cos(x * bend)) / bend], axis=1)
    else:
        v = np.stack([x, y, np.zeros_like(x)], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
    return Mesh(v, quads.astype(np.int64), np.zeros(len(quads), dtype=np.int64))


def _rotated(mesh: Mesh, seed: int = 0) -> Mesh:
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return Mesh(mesh.vertices @ q.T, mesh.faces, mesh.face_island)


@pytest.mark.parametrize("backend, tol", [("lscm", 1e-8), ("xatlas", 1e-2)])
def test_flat_chart_unwraps_isometrically(backend, tol):
    mesh = _rotated(_quad_grid())
    layout = unwrap(mesh, backend)
    got = unwrap_distortion(mesh, layout)
    assert layout.num_charts == 1
    assert got.l2_stretch == pytest.approx(1.0, abs=tol)
    assert got.area_distortion == pytest.approx(0.0, abs=tol)
    assert got.angle_distortion == pytest.approx(1.0, abs=tol)
    assert got.sym_dirichlet == pytest.approx(4.0, abs=4 * tol)


def test_developable_cylinder_patch_unwraps_nearly_isometrically_with_lscm():
    mesh = _quad_grid(12, bend=2.0)
    got = unwrap_distortion(mesh, unwrap(mesh))
    # Only the chordal faceting differs from a developable map.
    assert got.angle_distortion < 1.01
    assert got.area_distortion < 0.01


def test_lscm_gives_one_chart_per_island_piece_and_islands_share_no_uvs():
    mesh = _quad_grid(6)
    island = (np.arange(len(mesh.faces)) % 6 >= 3).astype(np.int64)  # two strips of columns
    island[:3] = 7  # a third island in one row: still edge-connected, one piece
    mesh = Mesh(mesh.vertices, mesh.faces, island)
    layout = unwrap(mesh)
    assert layout.num_islands == 3 and layout.num_charts == 3
    uv_sets = [set(layout.triangle_uv[layout.triangle_island == i].ravel()) for i in (0, 1, 7)]
    assert not (uv_sets[0] & uv_sets[1]) and not (uv_sets[0] & uv_sets[2]) and not (uv_sets[1] & uv_sets[2])
    assert np.all((layout.uvs >= 0) & (layout.uvs <= 1 + 1e-12))


def test_disconnected_island_becomes_one_chart_per_piece():
    mesh = _quad_grid(4)
    island = np.zeros(len(mesh.faces), dtype=np.int64)
    island[[0, 15]] = 1  # opposite corners: one island, two pieces
    layout = unwrap(Mesh(mesh.vertices, mesh.faces, island))
    assert layout.num_islands == 2 and layout.num_charts == 3


def test_hemisphere_island_stays_one_lscm_chart_while_xatlas_may_cut_it():
    ico = trimesh.creation.icosphere(subdivisions=3)
    keep = ico.vertices[ico.faces].mean(axis=1)[:, 2] > 0.0
    faces = np.full((int(keep.sum()), 4), -1, dtype=np.int64)
    faces[:, :3] = ico.faces[keep]
    mesh = Mesh(ico.vertices, faces, np.zeros(len(faces), dtype=np.int64))
    lscm = unwrap(mesh, "lscm")
    assert lscm.num_charts == 1
    assert unwrap(mesh, "xatlas").num_charts >= 1
    got = unwrap_distortion(mesh, lscm)
    assert np.isfinite(got.sym_dirichlet) and got.angle_distortion < 1.2  # conformal: angles kept


def test_unwrap_is_deterministic():
    mesh = _quad_grid(6, bend=1.0)
    a, b = unwrap(mesh), unwrap(mesh)
    np.testing.assert_array_equal(a.uvs, b.uvs)
    np.testing.assert_array_equal(a.triangle_uv, b.triangle_uv)


def test_written_obj_keeps_quads_groups_and_texture_coordinates(tmp_path):
    mesh = _quad_grid(3)
    mesh = Mesh(mesh.vertices, mesh.faces, (np.arange(9) >= 6).astype(np.int64))
    layout = unwrap(mesh)
    path = write_uv_obj(tmp_path / "out" / "uv.obj", mesh.vertices, layout)
    lines = path.read_text().splitlines()
    faces = [ln.split()[1:] for ln in lines if ln.startswith("f ")]
    assert sum(ln.startswith("v ") for ln in lines) == len(mesh.vertices)
    assert sum(ln.startswith("vt ") for ln in lines) == len(layout.uvs)
    assert [ln for ln in lines if ln.startswith("g ")] == ["g island_0", "g island_1"]
    assert len(faces) == 9 and all(len(f) == 4 for f in faces)
    # Every corner refers to a valid v/vt pair and the quad's positions are the input quad's.
    got = sorted(tuple(sorted(int(c.split("/")[0]) - 1 for c in f)) for f in faces)
    assert got == sorted(tuple(sorted(q)) for q in mesh.faces.tolist())


def test_lscm_chart_of_a_planar_triangle_reproduces_its_shape():
    v = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.5, 1.5, 0.0]])
    uv = lscm_chart(v, np.array([[0, 1, 2]]))
    np.testing.assert_allclose(
        np.linalg.norm(uv[:, None] - uv[None], axis=2),
        np.linalg.norm(v[:, None] - v[None], axis=2),
        atol=1e-9,
    )


def test_shelf_pack_separates_chart_bounding_boxes():
    charts = [np.random.default_rng(i).random((10, 2)) * (i + 1) for i in range(5)]
    packed = shelf_pack(charts)
    boxes = [(p.min(0), p.max(0)) for p in packed]
    for i in range(5):
        for j in range(i + 1, 5):
            overlap = np.minimum(boxes[i][1], boxes[j][1]) - np.maximum(boxes[i][0], boxes[j][0])
            assert np.any(overlap <= 0)
    assert max(p.max() for p in packed) == pytest.approx(1.0)


def test_bad_backend_and_empty_mesh_raise_clear_errors():
    with pytest.raises(ValueError, match="unknown UV backend 'nope'"):
        unwrap(_quad_grid(2), "nope")
    with pytest.raises(ValueError, match="no faces"):
        unwrap(Mesh(np.zeros((0, 3)), np.zeros((0, 4), dtype=np.int64)))
    if not bpy_available():
        with pytest.raises(ValueError, match="bpy"):
            unwrap(_quad_grid(2), "bpy")


def test_lscm_chart_handles_degenerate_only_vertices_and_disconnected_pieces():
    # Vertices 4, 5 touch only a zero-area triangle and 6..8 form a separate piece: libigl's
    # solver is singular on such systems, so each piece must be solved on its own.
    from sato_jax.mesh.uv import lscm_chart

    vertices = np.array(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 2, 0], [2, 2, 0], [5, 5, 5], [6, 5, 5], [5, 6, 5.0]]
    )
    triangles = np.array([[0, 1, 2], [0, 2, 3], [2, 4, 5], [6, 7, 8]])
    uv = lscm_chart(vertices, triangles)
    assert uv.shape == (9, 2) and np.all(np.isfinite(uv))
    # Each piece is isometric to its 3-D triangles (flat input): unit edges stay unit.
    assert np.isclose(np.linalg.norm(uv[1] - uv[0]), 1.0)
    assert np.isclose(np.linalg.norm(uv[7] - uv[6]), 1.0)
    assert uv[6:, 0].min() > uv[:4, 0].max()  # pieces do not overlap


@pytest.mark.skipif(
    not bpy_available(),
    reason="Blender's bpy is not importable (optional: pip install --no-deps -r requirements-blender.txt)",
)
def test_blender_angle_based_unwrap_keeps_islands_and_flattens_a_developable_patch():
    mesh = _quad_grid(8, bend=2.0)
    mesh.face_island = (np.arange(mesh.num_faces) >= mesh.num_faces // 2).astype(np.int64)
    layout = unwrap(mesh, "bpy")
    assert layout.backend == "bpy" and layout.num_islands == 2
    got = unwrap_distortion(mesh, layout)
    assert got.angle_distortion < 1.02 and got.area_distortion < 0.02 and got.flipped == 0
    # The two islands share no UV vertex: the seam between them is cut.
    uv_of = [set(layout.triangle_uv[layout.triangle_island == k].ravel()) for k in (0, 1)]
    assert not uv_of[0] & uv_of[1]


def test_blender_c_output_goes_to_stderr_so_stdout_stays_json_lines():
    # Blender's C code prints to fd 1 (import: "Unable to initialise audio"; unwrap warnings);
    # the guard moves fd-1 writes and the C library's buffered printf output to stderr. The last
    # call exercises the real import where bpy is installed (and is a no-op where it is not).
    code = (
        "import ctypes, os\n"
        "from sato_jax.eval.unwrap import blender_output_to_stderr, bpy_available\n"
        "print('{\"before\": 1}')\n"
        "with blender_output_to_stderr():\n"
        "    os.write(1, b'raw fd-1 write\\n')\n"
        "    ctypes.CDLL(None).printf(b'buffered printf\\n')\n"
        "print('{\"after\": 2}')\n"
        "bpy_available()\n"
        "print('{\"bpy\": 3}')\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.splitlines() == ['{"before": 1}', '{"after": 2}', '{"bpy": 3}'], res.stdout
    assert "raw fd-1 write" in res.stderr and "buffered printf" in res.stderr
