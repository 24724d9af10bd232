"""load_mesh: the polygon/UV-preserving OBJ reader, trimesh formats, and clear load errors."""

from __future__ import annotations

import re

import numpy as np
import pytest
import trimesh
from conftest import shared_mesh_params
from tokenizer_meshes import QUAD_OBJ

from sato_jax.mesh import Mesh, MeshLoadError, load_mesh, uv_islands


def _write(tmp_path, text, name="m.obj"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_obj_keeps_quads_resolves_negative_indices_and_tolerates_missing_mtllib(tmp_path):
    mesh = load_mesh(_write(tmp_path, QUAD_OBJ))
    assert isinstance(mesh, Mesh)
    assert mesh.vertices.dtype == np.float64 and mesh.vertices.shape == (6, 3)
    assert mesh.faces.dtype == np.int64
    # Second face: -5 → vertex 2 (0-based 1), -2 → 5 (4), -1 → 6 (5), -4 → 3 (2).
    assert mesh.faces.tolist() == [[0, 1, 2, 3], [1, 4, 5, 2]]


def test_obj_uv_islands_split_where_texture_coordinates_differ(tmp_path):
    # The two quads share edge 2-3 (1-based); corner vt 2/3 match on vertex 2 and 3 → one island.
    mesh = load_mesh(_write(tmp_path, QUAD_OBJ))
    assert mesh.face_island is not None and len(np.unique(mesh.face_island)) == 2  # vt differ at vertex 2
    joined = QUAD_OBJ.replace("f -5/5/1 -2/2/1 -1/3/1 -4/6/1", "f 2/2/1 5/5/1 6/6/1 3/3/1")
    mesh = load_mesh(_write(tmp_path, joined))
    assert mesh.face_island.tolist() == [0, 0]


def test_obj_without_vt_has_no_islands_and_accepts_v_slash_slash_vn(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\n"
    mesh = load_mesh(_write(tmp_path, text))
    assert mesh.face_island is None and mesh.faces.tolist() == [[0, 1, 2, -1]]


def test_obj_polygons_larger_than_quads_are_fan_triangulated_in_place(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 2 1 0\nv 1 2 0\nv 0 1 0\nv 5 5 5\nv 6 5 5\nv 5 6 5\nf 1 2 3 4 5\nf 6 7 8\n"
    mesh = load_mesh(_write(tmp_path, text))
    assert mesh.faces.tolist() == [[0, 1, 2, -1], [0, 2, 3, -1], [0, 3, 4, -1], [5, 6, 7, -1]]


@pytest.mark.parametrize(
    "text, reason",
    [
        ("", "no faces"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
        ("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", "NaN"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", "only 3 are defined"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n", "line 4: vertex index 0"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -4\n", "vertex index -4"),
        ("v 0 0 0\nv 1 0 0\nf 1 2\n", "at least 3 corners"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/a 2 3\n", "bad face corner"),
        ("v 0 0\nf 1 1 1\n", "3 coordinates"),
        ("v 0 0 x\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "bad vertex coordinate"),
    ],
)
def test_bad_obj_files_raise_mesh_load_error_naming_file_and_reason(tmp_path, text, reason):
    p = _write(tmp_path, text)
    with pytest.raises(MeshLoadError, match=re.escape(reason)) as info:
        load_mesh(p)
    assert str(p) in str(info.value)


def test_missing_and_unsupported_files_raise_mesh_load_error(tmp_path):
    with pytest.raises(MeshLoadError, match="no such file"):
        load_mesh(tmp_path / "absent.obj")
    with pytest.raises(MeshLoadError, match="unsupported"):
        load_mesh(_write(tmp_path, "hello", "notes.txt"))
    with pytest.raises(MeshLoadError, match="trimesh could not read"):
        load_mesh(_write(tmp_path, "garbage that is not a ply", "bad.ply"))


@pytest.mark.parametrize("suffix", [".ply", ".stl", ".off"])
def test_triangle_formats_load_through_trimesh(tmp_path, suffix):
    box = trimesh.creation.box()
    path = tmp_path / f"box{suffix}"
    box.export(path)
    mesh = load_mesh(path)
    assert mesh.faces.shape == (12, 4) and (mesh.faces[:, 3] == -1).all() and mesh.face_island is None
    # STL stores corners unshared: compare the distinct positions.
    assert np.allclose(np.unique(mesh.vertices.round(6), axis=0), np.unique(box.vertices.round(6), axis=0))


def test_glb_is_converted_from_y_up_to_z_up(tmp_path):
    tall = trimesh.creation.box(extents=(1.0, 4.0, 2.0))  # tallest along glTF's up axis, Y
    path = tmp_path / "tall.glb"
    tall.export(path)
    mesh = load_mesh(path)
    extent = np.ptp(mesh.vertices, axis=0)
    assert np.allclose(extent, [1.0, 2.0, 4.0])  # now tallest along Z


def test_uv_islands_helper_connects_only_through_matching_position_and_vt():
    faces = np.array([[0, 1, 2, -1], [2, 1, 3, -1], [3, 1, 4, -1]])
    vt = np.array([[0, 1, 2, -1], [2, 1, 3, -1], [7, 8, 9, -1]])  # third face: different vt on edge 1-3
    assert uv_islands(faces, vt).tolist() == [0, 0, 1]


MANIFEST_ISLANDS = {
    "spot_quadrangulated.obj": 13,
    "spot_triangulated.obj": 13,
    "spot_control_mesh.obj": 13,
    "bob_tri.obj": 3,
    "avocado.obj": 3,
    "makehuman_base.obj": 444,
    "makehuman_hair_bob01.obj": 34,
    "kenney_lanternDouble.obj": 189,
    "pizza.obj": 4740,
}


@pytest.mark.parametrize("path", shared_mesh_params(), ids=lambda p: getattr(p, "name", "none"))
def test_shared_meshes_load_with_manifest_face_and_island_counts(path):
    mesh = load_mesh(path)
    text = path.read_text(errors="replace")
    sizes = [len(line.split()) - 1 for line in text.splitlines() if line.startswith("f ")]
    expected_faces = sum(1 if n <= 4 else n - 2 for n in sizes)
    assert mesh.num_faces == expected_faces
    assert int((mesh.faces[:, 3] >= 0).sum()) == sum(n == 4 for n in sizes)
    if path.name in MANIFEST_ISLANDS:
        assert len(np.unique(mesh.face_island)) == MANIFEST_ISLANDS[path.name]
    else:
        assert mesh.face_island is None


def test_shared_meshes_folder_is_reported_when_absent(shared_meshes_dir):
    assert any(shared_meshes_dir.glob("*.obj"))


def test_output_path_problem_names_what_blocks_a_file_or_directory_output(tmp_path):
    from sato_jax.mesh import output_path_problem

    a_file = tmp_path / "a.obj"
    a_file.write_text("")
    assert output_path_problem(tmp_path / "new" / "deeper" / "out.obj") is None  # parents are made
    assert output_path_problem(tmp_path / "new_dir", directory=True) is None
    assert output_path_problem(tmp_path, directory=True) is None  # an existing directory is fine
    assert output_path_problem(a_file) is None  # a file output may replace a file
    assert output_path_problem(a_file / "x" / "out.obj") == f"{a_file} is not a directory"
    assert output_path_problem(a_file, directory=True) == f"{a_file} exists and is not a directory"
    assert output_path_problem(tmp_path) == f"{tmp_path} is a directory"


def test_a_directory_given_as_a_mesh_file_is_named_as_one(tmp_path):
    with pytest.raises(MeshLoadError, match="a directory, not a mesh file"):
        load_mesh(tmp_path)


def test_texture_coordinates_with_nan_are_refused_where_uvs_are_read(tmp_path):
    path = tmp_path / "m.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt nan 0\nvt 0 1\nf 1/1 2/2 3/3\n")
    assert load_mesh(path).num_faces == 1  # geometry only: the UVs are not read
    with pytest.raises(MeshLoadError, match="texture coordinates contain NaN or inf"):
        load_mesh(path, uvs=True)


@pytest.mark.parametrize("suffix", [".obj", ".glb", ".ply", ".stl"])
def test_an_empty_file_of_any_format_is_said_to_be_empty(tmp_path, suffix):
    path = tmp_path / f"m{suffix}"
    path.write_bytes(b"")
    with pytest.raises(MeshLoadError, match=r"empty file \(0 bytes\)") as err:
        load_mesh(path)
    assert err.value.kind == "empty"


def test_output_path_problem_refuses_another_suffix_than_the_format_written(tmp_path):
    from sato_jax.mesh import output_path_problem

    assert output_path_problem(tmp_path / "r.PNG", suffix=".png") is None
    assert (
        output_path_problem(tmp_path / "r.jpg", suffix=".png")
        == "this output is written as PNG: give a .png path"
    )
