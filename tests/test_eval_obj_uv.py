"""Artist UVs read from an OBJ: coordinates, islands and their distortion."""

import numpy as np
import pytest

from sato_jax.data import MeshLoadError
from sato_jax.eval.obj_uv import artist_uv_distortion, read_obj_uv


def _write_two_island_obj(path, k=0.0):
    """Two unit quads side by side (one pentagon-free strip), each its own UV island; UVs sheared by k."""
    v = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0), (2, 1, 0)]
    uv = [(x + k * y, y) for x, y, _ in v[:4]] + [(x + k * y + 5, y) for x, y, _ in (v[1], v[4], v[5], v[2])]
    lines = [f"v {x} {y} {z}" for x, y, z in v] + [f"vt {a} {b}" for a, b in uv]
    lines += ["f 1/1 2/2 3/3 4/4", "f 2/5 5/6 6/7 3/8"]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_read_obj_uv_fans_polygons_and_finds_islands(tmp_path):
    vertices, triangles, uvs, uv_triangles, island = read_obj_uv(_write_two_island_obj(tmp_path / "m.obj"))
    assert vertices.shape == (6, 3) and uvs.shape == (8, 2)
    np.testing.assert_array_equal(triangles, [[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]])
    np.testing.assert_array_equal(uv_triangles, [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    assert island[0] == island[1] != island[2] == island[3]


@pytest.mark.parametrize("k", [0.0, 0.5])
def test_artist_uv_distortion_matches_the_analytic_shear(tmp_path, k):
    got = artist_uv_distortion(_write_two_island_obj(tmp_path / "m.obj", k))
    root = np.sqrt(k * k + 4)
    s1, s2 = np.sqrt((2 + k * k + k * root) / 2), np.sqrt((2 + k * k - k * root) / 2)
    assert got.angle_distortion == pytest.approx(s1 / s2)
    assert got.area_distortion == pytest.approx(0.0, abs=1e-12)


def test_faces_without_texture_coordinates_are_a_load_error(tmp_path):
    path = tmp_path / "novt.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(MeshLoadError, match="novt.obj.*vt index"):
        read_obj_uv(path)
    (tmp_path / "bad.obj").write_text("v 0 0 0\nvt 0 0\nf 1/1 2/1 3/1\n")
    with pytest.raises(MeshLoadError, match="vertex index 2 out of range"):
        read_obj_uv(tmp_path / "bad.obj")


def test_spot_artist_uvs_have_plausible_distortion(shared_meshes_dir):
    got = artist_uv_distortion(shared_meshes_dir / "spot_triangulated.obj")
    assert 0.8 < got.l2_stretch < 1.2 and 1.0 < got.angle_distortion < 2.0 and got.sym_dirichlet > 4.0


def test_group_islands_follow_load_mesh_face_order_including_fans(tmp_path):
    from sato_jax.data import load_mesh
    from sato_jax.eval.obj_uv import obj_group_islands

    path = tmp_path / "g.obj"
    verts = "\n".join(f"v {np.cos(a)} {np.sin(a)} 0" for a in np.linspace(0, 5, 6)) + "\nv 0 0 1\n"
    # A face before any group, a pentagon (3 fan triangles) in group "b", then a group "a" and back to "b".
    path.write_text(verts + "f 1 2 7\ng b\nf 1 2 3 4 5\ng a\nf 2 3 7\ng b\nf 3 4 7\n")
    mesh = load_mesh(path)
    got = obj_group_islands(path, mesh.num_faces)
    np.testing.assert_array_equal(got, [0, 1, 1, 1, 2, 1])
    with pytest.raises(MeshLoadError, match="found 6 faces"):
        obj_group_islands(path, 5)
