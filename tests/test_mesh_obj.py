"""The one OBJ parser: artist UVs (coordinates, vt islands) and g/o group islands."""

import numpy as np
import pytest
from conftest import write_two_island_obj

from sato_jax.mesh import MeshLoadError, load_mesh
from sato_jax.mesh.obj import obj_group_islands, read_obj, read_obj_uv


def test_read_obj_uv_fans_polygons_and_finds_islands(tmp_path):
    vertices, triangles, uvs, uv_triangles, island = read_obj_uv(write_two_island_obj(tmp_path / "m.obj"))
    assert vertices.shape == (6, 3) and uvs.shape == (8, 2)
    np.testing.assert_array_equal(triangles, [[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]])
    np.testing.assert_array_equal(uv_triangles, [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    assert island[0] == island[1] != island[2] == island[3]


def test_faces_without_texture_coordinates_are_a_load_error(tmp_path):
    path = tmp_path / "novt.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(MeshLoadError, match="novt.obj.*vt index"):
        read_obj_uv(path)
    (tmp_path / "bad.obj").write_text("v 0 0 0\nvt 0 0\nf 1/1 2/1 3/1\n")
    with pytest.raises(MeshLoadError, match="face references vertex 3 but only 1 are defined"):
        read_obj_uv(tmp_path / "bad.obj")


def test_group_islands_follow_load_mesh_face_order_including_fans(tmp_path):
    path = tmp_path / "g.obj"
    verts = "\n".join(f"v {np.cos(a)} {np.sin(a)} 0" for a in np.linspace(0, 5, 6)) + "\nv 0 0 1\n"
    # A face before any group, a pentagon (3 fan triangles) in group "b", then a group "a" and back to "b".
    path.write_text(verts + "f 1 2 7\ng b\nf 1 2 3 4 5\ng a\nf 2 3 7\ng b\nf 3 4 7\n")
    mesh = load_mesh(path)
    got = obj_group_islands(path, mesh.num_faces)
    np.testing.assert_array_equal(got, [0, 1, 1, 1, 2, 1])
    with pytest.raises(MeshLoadError, match="found 6 faces"):
        obj_group_islands(path, 5)


def test_read_obj_keeps_quads_vt_indices_and_groups_and_reads_uvs_on_request(tmp_path):
    path = tmp_path / "m.obj"
    path.write_text(
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\no first\nf 1/1 2/2 3/3 4/3\ng\nf 1 3 4\n"
    )
    obj = read_obj(path)
    assert obj.uvs is None and obj.any_vt and obj.missing_vt_line == 11
    np.testing.assert_array_equal(obj.faces, [[0, 1, 2, 3], [0, 2, 3, -1]])
    np.testing.assert_array_equal(obj.faces_vt, [[0, 1, 2, 2], [-1, -1, -1, -1]])
    np.testing.assert_array_equal(obj.face_group, [0, 1])
    np.testing.assert_array_equal(read_obj(path, uvs=True).uvs, [[0, 0], [1, 0], [1, 1]])
    path.write_text("v 0 0 0\nvt 0\n")
    assert read_obj(path).uvs is None
    with pytest.raises(MeshLoadError, match="line 2: texture coordinate needs 2 values"):
        read_obj(path, uvs=True)


def test_read_obj_uv_islands_are_load_mesh_islands_per_triangle(shared_meshes_dir):
    path = shared_meshes_dir / "spot_quadrangulated.obj"
    mesh = load_mesh(path)
    vertices, triangles, _, _, island = read_obj_uv(path)
    np.testing.assert_array_equal(triangles, mesh.triangles())
    np.testing.assert_array_equal(island, np.repeat(mesh.face_island, np.where(mesh.is_quad(), 2, 1)))


_TRI = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"


@pytest.mark.parametrize(
    "bad_face, reason",
    [
        ("f 1// 2//", "line 7: face needs at least 3 corners, got 2"),
        ("f 1 2 x", "line 7: bad face corner 'x'"),
        ("f 1 2 0", "line 7: vertex index 0 is invalid"),
        ("f 1 2 9", "line 7: face references vertex 9 but only 4 are defined"),
        ("f 1/1 2/1 3/7", "line 7: face references texture coordinate 7 but only 1 exist"),
    ],
)
def test_a_malformed_face_is_skipped_and_counted_with_its_line(tmp_path, bad_face, reason):
    path = tmp_path / "m.obj"
    path.write_text(_TRI + "vt 0 0\nf 1/1 2/1 3/1\n" + bad_face + "\nf 1/1 3/1 4/1\n")
    mesh = load_mesh(path)
    assert mesh.num_faces == 2 and mesh.skipped_faces == 1
    assert mesh.first_skip.startswith(reason)


def test_vt_indices_without_vt_records_mean_no_uvs(tmp_path):
    path = tmp_path / "m.obj"
    path.write_text(_TRI + "f 1/24 2/25 3/26 4/27\n")
    mesh = load_mesh(path)
    assert mesh.num_faces == 1 and mesh.face_island is None and mesh.skipped_faces == 0


def test_backslash_continued_face_lines_are_joined(tmp_path):
    path = tmp_path / "m.obj"
    path.write_text(_TRI + "f 1 2 \\\n 3 4\n")
    mesh = load_mesh(path)
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2, 3]])
    assert mesh.skipped_faces == 0


def test_a_file_whose_every_face_is_malformed_is_one_error_naming_the_first(tmp_path):
    path = tmp_path / "m.obj"
    path.write_text(_TRI + "f 1 2\nf 1 x 3\n")
    with pytest.raises(
        MeshLoadError, match=r"m.obj: no usable face: all 2 face records are malformed .*line 5"
    ):
        load_mesh(path)


def test_a_bad_vertex_coordinate_names_its_line(tmp_path):
    path = tmp_path / "m.obj"
    path.write_text("v 0 0 0\n# note\nv 1 1 zz\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(MeshLoadError, match=r"m.obj: line 3: bad vertex coordinate 'zz'"):
        load_mesh(path)


def test_well_formed_files_load_unchanged_and_report_no_skips(tmp_path):
    mesh = load_mesh(write_two_island_obj(tmp_path / "m.obj"))
    assert mesh.skipped_faces == 0 and mesh.first_skip == "" and mesh.num_faces == 2
