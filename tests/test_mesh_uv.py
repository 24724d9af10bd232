"""UV islands through every format: GLB/PLY readers (welded positions, UV connectivity), explicit
island ids written by `write_mesh`, and the packed per-island parameterization it stores."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh
from conftest import SHARED_MESHES, shared_mesh_paths

from sato_jax.mesh import Mesh, load_mesh, write_mesh
from sato_jax.mesh.obj import read_obj
from sato_jax.mesh.topology import face_components
from sato_jax.mesh.triangulate import triangulate_faces
from sato_jax.mesh.uv import island_pieces, parameterize

UV_MESHES = [
    pytest.param(p, marks=pytest.mark.slow) if p.stem == "pizza" else p  # 4,740 islands: ~1 min
    for p in shared_mesh_paths()
    if read_obj(p).any_vt
]
needs_meshes = pytest.mark.skipif(not UV_MESHES, reason=f"no shared meshes with UVs at {SHARED_MESHES}")


def same_partition(a, b) -> bool:
    """Equal face partitions up to relabelling."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return False
    pairs = np.unique(np.stack([a, b], axis=1), axis=0)
    return len(pairs) == len(np.unique(a)) == len(np.unique(b))


def _position_key(points) -> list[tuple]:
    rounded = np.round(np.asarray(points, np.float32).astype(np.float64), 5)
    return [tuple(sorted(map(tuple, tri))) for tri in rounded]


def obj_face_of_triangles(obj_mesh: Mesh, tri_positions: np.ndarray) -> np.ndarray:
    """For triangles given by their 3 corner positions (T, 3, 3), the OBJ face each one covers
    (any 3 corners of a triangle or quad, so either quad diagonal matches); -1 when none or more
    than one face does (coincident faces, e.g. hair cards on duplicate vertices)."""
    lut: dict[tuple, int] = {}
    for f, face in enumerate(obj_mesh.faces):
        corners = face[face >= 0]
        for comb in itertools.combinations(corners, 3):
            key = _position_key(obj_mesh.vertices[list(comb)][None])[0]
            lut[key] = f if lut.get(key, f) == f else -1
    return np.array([lut.get(k, -1) for k in _position_key(tri_positions)])


def glb_like_trimesh(path, out):
    """Export an OBJ to GLB with trimesh, one vertex per (v, vt) corner pair and the OBJ's own fan
    triangles in order (so GLB triangle t is the OBJ's fan triangle t)."""
    obj = read_obj(path, uvs=True)
    pair, corner = np.unique(
        np.stack([obj.faces.ravel(), obj.faces_vt.ravel()], 1), axis=0, return_inverse=True
    )
    corner = np.where(obj.faces >= 0, corner.reshape(obj.faces.shape), -1)
    valid = pair[:, 0] >= 0
    remap = np.cumsum(valid) - 1
    tris = remap[triangulate_faces(corner)[0]]
    pair = pair[valid]
    visual = trimesh.visual.TextureVisuals(uv=obj.uvs[pair[:, 1]])
    trimesh.Trimesh(obj.vertices[pair[:, 0]], tris, visual=visual, process=False).export(out)
    return out


@needs_meshes
@pytest.mark.parametrize("path", UV_MESHES, ids=lambda p: getattr(p, "stem", str(p)))
def test_obj_exported_to_glb_keeps_the_obj_islands_face_for_face(path, tmp_path):
    obj_mesh = load_mesh(path)
    got = load_mesh(glb_like_trimesh(path, tmp_path / f"{path.stem}.glb"))
    assert got.face_island is not None and got.island_source == "uv"
    tri_face = triangulate_faces(obj_mesh.faces)[1]  # GLB triangle t = OBJ fan triangle t
    assert got.num_faces == len(tri_face)
    # Every shared mesh, makehuman_hair_bob01 included: its coincident duplicate vertices carry
    # equal-valued vt lines, yet stay two vertices (alike in every attribute) and so two islands.
    assert same_partition(obj_mesh.face_island[tri_face], got.face_island)
    assert len(np.unique(got.face_island)) == len(np.unique(obj_mesh.face_island))


@needs_meshes
@pytest.mark.parametrize("path", UV_MESHES, ids=lambda p: getattr(p, "stem", str(p)))
def test_obj_loaded_and_exported_by_trimesh_gives_the_same_islands(path, tmp_path):
    obj_mesh = load_mesh(path)
    glb = tmp_path / f"{path.stem}.glb"
    trimesh.load(path, force="mesh", process=False).export(glb)  # triangulated, maybe reordered
    got = load_mesh(glb)
    assert got.face_island is not None and got.island_source == "uv"
    # Match triangles to OBJ faces by position, in the OBJ's frame (our reader turns glTF's Y-up
    # into Z-up: undo that).
    v = got.vertices
    face = obj_face_of_triangles(obj_mesh, np.stack([v[:, 0], v[:, 2], -v[:, 1]], axis=1)[got.faces[:, :3]])
    ok = face >= 0
    assert ok.mean() > 0.9  # makehuman_hair_bob01: 7 % of its triangles lie on coincident faces
    assert same_partition(obj_mesh.face_island[face[ok]], got.face_island[ok])
    assert len(np.unique(got.face_island)) == len(np.unique(obj_mesh.face_island))


def _flat_shaded_prism(k=6):
    """Per-triangle corners (positions, uvs, normals) of a flat-shaded k-sided prism: the side is one
    UV strip (its seam at u = 0 / 1), each cap its own island: 3 islands."""
    angle = np.arange(k) * 2 * np.pi / k
    ring = np.stack([np.cos(angle), np.sin(angle)], 1)[np.arange(k + 1) % k]  # ring[k] is ring[0]
    pos, uv, nrm = [], [], []
    for i in range(k):
        quad = [[*ring[i], 0], [*ring[i + 1], 0], [*ring[i + 1], 1], [*ring[i], 1]]
        quad_uv = [[i / k, 0], [(i + 1) / k, 0], [(i + 1) / k, 1], [i / k, 1]]
        mid = (ring[i] + ring[i + 1]) / 2
        for t in ((0, 1, 2), (0, 2, 3)):
            pos += [quad[j] for j in t]
            uv += [quad_uv[j] for j in t]
            nrm += [[*(mid / np.linalg.norm(mid)), 0]] * 3
    for z, offset in ((0, 2.0), (1, 4.0)):
        for i in range(k):
            tri = [[0, 0, z], [*ring[i], z], [*ring[i + 1], z]][:: 2 * z - 1]  # bottom cap faces down
            pos += tri
            uv += [[p[0] / 2 + offset, p[1] / 2] for p in tri]
            nrm += [[0, 0, 2 * z - 1]] * 3
    return np.array(pos, float), np.array(uv, float), np.array(nrm, float)


def _export_with_normals(path, vertices, faces, uv, normals):
    mesh = trimesh.Trimesh(
        vertices, faces, vertex_normals=normals, visual=trimesh.visual.TextureVisuals(uv=uv), process=False
    )
    mesh.export(path, **({"include_normals": True} if path.suffix == ".glb" else {"vertex_normal": True}))


@pytest.mark.parametrize("ext", ["glb", "ply"])
def test_vertices_split_for_hard_edge_normals_weld_back_into_one_island(ext, tmp_path):
    pos, uv, nrm = _flat_shaded_prism()
    # As an indexing exporter writes it: one vertex per distinct (position, uv, normal).
    unique, corner = np.unique(np.concatenate([pos, uv, nrm], 1), axis=0, return_inverse=True)
    assert len(unique) == 38  # 4 per side face (each its own normal) + 7 per cap
    path = tmp_path / f"prism.{ext}"
    _export_with_normals(path, unique[:, :3], corner.reshape(-1, 3), unique[:, 3:5], unique[:, 5:])
    raw = trimesh.load(path, force="mesh", process=False)
    assert len(np.unique(face_components(np.asarray(raw.faces), "edge"))) == 8, (
        "index connectivity over-splits"
    )
    got = load_mesh(path)
    assert got.num_vertices == 14
    assert len(np.unique(got.face_island)) == 3


@pytest.mark.parametrize("ext", ["glb", "ply"])
def test_coincident_twins_alike_in_every_attribute_stay_two_islands(ext, tmp_path):
    # Two unit squares meeting along x = 1 with equal UVs there, as two separate pieces (the
    # source had two vertices at each point of that edge, like makehuman_hair_bob01's cards).
    # With different normals on the two sides (a hard edge) they are one surface split for shading.
    v = np.array(
        [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0]], float
    )
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    uv = v[:, :2] / 2
    for hard_edge, want in ((False, 2), (True, 1)):
        nrm = np.tile([0.0, 0.0, 1.0], (8, 1))
        if hard_edge:
            nrm[4:] = [0.0, 0.6, 0.8]
        path = tmp_path / f"twins{int(hard_edge)}.{ext}"
        _export_with_normals(path, v, f, uv, nrm)
        got = load_mesh(path)
        assert got.num_vertices == 6
        assert len(np.unique(got.face_island)) == want, (ext, hard_edge)


def test_glb_primitives_sharing_a_material_join_across_their_border(tmp_path):
    # One UV-continuous strip stored as two primitives: glTF cannot share a vertex between them.
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    material = trimesh.visual.material.PBRMaterial(baseColorFactor=[255, 0, 0, 255])
    scene = trimesh.Scene()
    for shift in (0.0, 1.0):
        v = square + [shift, 0, 0]
        visual = trimesh.visual.TextureVisuals(uv=v[:, :2] / 2, material=material)
        scene.add_geometry(trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], visual=visual, process=False))
    path = tmp_path / "two_primitives.glb"
    scene.export(path)
    got = load_mesh(path)
    assert got.num_vertices == 6
    assert len(np.unique(got.face_island)) == 1


def test_glb_and_ply_with_per_vertex_uvs_split_at_a_seam_give_two_islands(tmp_path):
    # Two triangles sharing edge (1, 2): split vertices there, UVs equal on one side only. No vertex
    # is used twice (unindexed triangles): such a file carries no connectivity, so twins weld.
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    f = np.array([[0, 1, 2], [3, 5, 4]])
    for seam, want in ((False, 1), (True, 2)):
        uv = np.array([[0, 0], [1, 0], [0, 1], [1, 0], [0, 1], [1, 1]], float)
        if seam:
            uv[3:] += 3.0
        for ext in ("glb", "ply"):
            path = tmp_path / f"m{int(seam)}.{ext}"
            visual = trimesh.visual.TextureVisuals(uv=uv)
            trimesh.Trimesh(v, f, visual=visual, process=False).export(path)
            got = load_mesh(path)
            assert got.num_vertices == 4, "seam-split positions are welded for the geometry"
            assert len(np.unique(got.face_island)) == want, (ext, seam)


def test_glb_without_uvs_still_has_no_islands(tmp_path):
    path = tmp_path / "plain.glb"
    trimesh.creation.box().export(path)
    got = load_mesh(path)
    assert got.face_island is None and got.island_source is None


def _disconnected_island_mesh(quads: bool) -> Mesh:
    """A 4x2 grid whose island 0 is two pieces (columns 0 and 2) that share no edge."""
    xs, ys = np.meshgrid(np.arange(5.0), np.arange(3.0))
    v = np.stack([xs.ravel(), ys.ravel(), 0.1 * (xs.ravel() ** 2)], axis=1)
    faces, island = [], []
    for i in range(4):
        for j in range(2):
            a, b, c, d = j * 5 + i, j * 5 + i + 1, (j + 1) * 5 + i + 1, (j + 1) * 5 + i
            k = 0 if i in (0, 2) else i
            if quads:
                faces.append([a, b, c, d])
                island.append(k)
            else:
                faces += [[a, b, c, -1], [a, c, d, -1]]
                island += [k, k]
    return Mesh(v, np.array(faces, np.int64), np.array(island, np.int64))


@pytest.mark.parametrize("quads", [False, True], ids=["tri", "quad"])
def test_parameterize_packs_charts_in_the_unit_square_without_overlap(quads):
    mesh = _disconnected_island_mesh(quads)
    layout = parameterize(mesh.vertices, mesh.faces, mesh.face_island)
    assert layout.num_charts == 4  # island 0 has two pieces, islands 1 and 3 one each
    assert np.array_equal(layout.face_chart, island_pieces(mesh.faces, mesh.face_island))
    assert layout.uvs.min() >= 0 and layout.uvs.max() <= 1 + 1e-12
    assert np.array_equal(layout.faces_uv >= 0, mesh.faces >= 0), "quads keep 4 UV corners"
    # No UV index is shared between charts, and chart bounding boxes do not overlap.
    boxes = []
    for c in range(layout.num_charts):
        idx = np.unique(layout.faces_uv[layout.face_chart == c])
        idx = idx[idx >= 0]
        others = layout.faces_uv[layout.face_chart != c]
        assert not np.isin(idx, others).any()
        boxes.append((layout.uvs[idx].min(0), layout.uvs[idx].max(0)))
    for (lo1, hi1), (lo2, hi2) in itertools.combinations(boxes, 2):
        assert np.any(hi1 <= lo2 + 1e-12) or np.any(hi2 <= lo1 + 1e-12)


@pytest.mark.parametrize("ext", ["obj", "glb", "ply"])
@pytest.mark.parametrize("quads", [False, True], ids=["tri", "quad"])
def test_written_islands_read_back_from_ids_even_when_an_island_is_not_edge_connected(ext, quads, tmp_path):
    mesh = _disconnected_island_mesh(quads)
    path = write_mesh(tmp_path / f"m.{ext}", mesh)
    back = load_mesh(path, uvs=True)
    assert back.island_source == "ids"
    want = mesh.face_island if ext == "obj" else np.repeat(mesh.face_island, np.where(mesh.is_quad(), 2, 1))
    assert same_partition(back.face_island, want)
    assert len(np.unique(back.face_island)) == 3
    # UV connectivity alone sees island 0's two pieces as two islands: the ids are what keeps it.
    assert len(np.unique(load_mesh(path, islands="uv").face_island)) == 4
    assert back.uvs is not None and back.uvs.min() >= -1e-6 and back.uvs.max() <= 1 + 1e-6
    if ext == "obj":
        assert np.array_equal(back.faces, mesh.faces), "OBJ keeps quads and vertex order"
        text = path.read_text()
        assert "vt " in text and "/" in text.split("\nf ", 1)[1].splitlines()[0]


def test_write_without_uvs_keeps_island_ids_only(tmp_path):
    mesh = _disconnected_island_mesh(True)
    path = write_mesh(tmp_path / "m.obj", mesh, uvs=False)
    assert "vt " not in path.read_text()
    back = load_mesh(path)
    assert back.island_source == "ids" and same_partition(back.face_island, mesh.face_island)


def test_artist_obj_groups_are_not_taken_for_island_ids(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\n"
    text += "g body\nf 1/1 2/2 3/3\ng island_x\nf 2/2 4/4 3/3\n"
    path = tmp_path / "artist.obj"
    path.write_text(text)
    got = load_mesh(path)
    assert got.island_source == "uv" and got.face_island.tolist() == [0, 0]


@needs_meshes
@pytest.mark.parametrize("path", UV_MESHES, ids=lambda p: getattr(p, "stem", str(p)))
@pytest.mark.parametrize("ext", ["obj", "glb"])
def test_decoded_shared_mesh_round_trips_its_islands(path, ext, tmp_path):
    from sato_jax.tokenizer import decode, encode

    source = load_mesh(path)
    mode = "quad" if source.is_quad().any() else "tri"
    tokens = encode(source.vertices, source.faces, mode=mode, face_island=source.face_island)
    mesh = decode(tokens, mode=mode).to_mesh(repair=True)
    back = load_mesh(write_mesh(tmp_path / f"out.{ext}", mesh))
    want = mesh.face_island if ext == "obj" else np.repeat(mesh.face_island, np.where(mesh.is_quad(), 2, 1))
    assert back.island_source == "ids" and same_partition(back.face_island, want)


def test_a_chart_whose_parts_meet_only_at_a_vertex_after_dropping_zero_area_faces_still_unwraps():
    # A = (0, 1, 2) and B = (2, 3, 4) are edge-connected only through C = (1, 2, 3), which has
    # zero area (1, 2, 3 collinear): once C is dropped they meet at vertex 2 alone. The pins (the
    # x extremes 0 and 1) both lie in A, so B keeps its freedom and libigl's system is singular.
    import igl

    v = np.array([[0, 0, 0], [4, 0, 0], [2, 1, 0], [1, 1.5, 0], [2, 2.5, 0.3]], float)
    faces = np.array([[0, 1, 2, -1], [1, 3, 2, -1], [2, 3, 4, -1]])
    with pytest.raises(RuntimeError):
        igl.lscm(v, np.array([[0, 1, 2], [2, 3, 4]]), np.array([0, 1]), np.array([[0.0, 0], [4, 0]]))
    layout = parameterize(v, faces, np.zeros(3, np.int64))
    assert layout.num_charts == 1 and np.isfinite(layout.uvs).all()
    uv = layout.uvs[layout.faces_uv[:, :3]]
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    area = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    assert area[0] > 0 and area[2] > 0  # both real triangles keep a non-degenerate UV triangle
