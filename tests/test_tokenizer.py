"""Tokenizer tests: exactness against the literal SPEC reference, round trips, decode robustness."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tokenizer_meshes import edge_fan, fin, grid, shuffle_mesh, split_some_quads, torus
from tokenizer_reference import compact, ref_decode, ref_encode

from sato_jax.mesh import normalize_vertices
from sato_jax.tokenizer import (
    canonical_faces,
    decode,
    encode,
    encode_with_report,
    mesh_stats,
    orient_faces,
    roundtrip_exact,
    sequence_stats,
    vocab,
)
from sato_jax.tokenizer.quantize import (
    cell_keys,
    codes_to_cells,
    dequantize,
    keys_to_cells,
    level_codes,
    quantize,
)

SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _icosphere():
    m = trimesh.creation.icosphere(subdivisions=2)
    return np.asarray(m.vertices), np.asarray(m.faces, np.int64)


def _mixed_torus(seed=0):
    rng = np.random.default_rng(seed)
    v, f = torus(9, 7, rng, jitter=0.01)
    return v, split_some_quads(f, rng, 0.4)


PROCEDURAL = {
    "torus": lambda: torus(12, 8),
    "grid": lambda: grid(9, 6, np.random.default_rng(1)),
    "icosphere": _icosphere,
    "mixed_torus": _mixed_torus,
    "fin": fin,
    "edge_fan": edge_fan,
}


def _islands(faces, n_islands, seed=0):
    return np.random.default_rng(seed).integers(0, n_islands, size=len(faces))


# ---------------------------------------------------------------- quantization


def test_quantize_follows_spec_formula_and_dequantize_gives_cell_centres():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(200, 3)) * [3.0, 1.0, 0.5] + [10, -2, 7]
    lo, hi = v.min(0), v.max(0)
    expected = np.clip(np.floor(((v - (lo + hi) / 2) / np.max(hi - lo) + 0.5) * 512), 0, 511)
    q = quantize(v)
    assert q.dtype == np.int64 and np.array_equal(q, expected)
    assert q[:, 0].max() == 511 and q[:, 0].min() == 0  # longest axis spans the grid
    unit = normalize_vertices(v)
    assert np.isclose(np.ptp(unit, axis=0).max(), 1.0) and np.allclose((unit.max(0) + unit.min(0)) / 2, 0)
    centres = dequantize(np.array([[0, 255, 511]]))
    assert centres.dtype == np.float32
    assert np.allclose(centres, [[0.5 / 512 - 0.5, 255.5 / 512 - 0.5, 511.5 / 512 - 0.5]])


def test_level_codes_invert_and_are_z_major():
    rng = np.random.default_rng(1)
    q = rng.integers(0, 512, size=(500, 3))
    c1, c2, c3 = level_codes(q)
    assert c1.max() < 64 and c2.max() < 512 and c3.max() < 4096
    assert np.array_equal(codes_to_cells(c1, c2, c3), q)
    assert np.array_equal(keys_to_cells(cell_keys(q)), q)
    # Sorting cell keys sorts by (z, y, x).
    assert np.array_equal(np.argsort(cell_keys(q), kind="stable"), np.lexsort((q[:, 0], q[:, 1], q[:, 2])))
    # Axis roles: x only moves the lowest digit of each code.
    assert (
        level_codes(np.array([[128, 0, 0]]))[0][0] == 1 and level_codes(np.array([[0, 0, 128]]))[0][0] == 16
    )


def test_quantize_rejects_nan_and_empty():
    with pytest.raises(ValueError, match="NaN"):
        quantize(np.array([[0.0, np.nan, 0.0], [1, 1, 1]]))
    with pytest.raises(ValueError, match="empty"):
        quantize(np.zeros((0, 3)))


# ---------------------------------------------------------------- exactness vs reference


@pytest.mark.parametrize("name", sorted(PROCEDURAL))
@pytest.mark.parametrize("mode", ["tri", "quad"])
@pytest.mark.parametrize("uv", [False, True])
def test_encode_matches_reference_encoder_on_procedural_meshes(name, mode, uv):
    v, f = PROCEDURAL[name]()
    isl = _islands(f, 3) if uv else None
    assert encode(v, f, mode=mode, face_island=isl).tolist() == ref_encode(v, f, mode, isl)


@SETTINGS
@given(
    nu=st.integers(3, 9),
    nv=st.integers(3, 7),
    split=st.floats(0, 1),
    n_islands=st.integers(0, 4),
    seed=st.integers(0, 2**31),
    mode=st.sampled_from(["tri", "quad"]),
)
def test_encode_matches_reference_encoder_on_random_meshes(nu, nv, split, n_islands, seed, mode):
    rng = np.random.default_rng(seed)
    v, f = torus(nu, nv, rng, jitter=0.02)
    f = split_some_quads(f, rng, split)
    isl = _islands(f, n_islands, seed) if n_islands else None
    v, f, isl = shuffle_mesh(v, f, rng, isl)
    assert encode(v, f, mode=mode, face_island=isl).tolist() == ref_encode(v, f, mode, isl)


@SETTINGS
@given(
    nx=st.integers(1, 8),
    ny=st.integers(1, 6),
    split=st.floats(0, 1),
    n_islands=st.integers(0, 3),
    seed=st.integers(0, 2**31),
    mode=st.sampled_from(["tri", "quad"]),
)
def test_roundtrip_is_exact_on_random_manifold_meshes(nx, ny, split, n_islands, seed, mode):
    rng = np.random.default_rng(seed)
    v, f = grid(nx, ny, rng) if seed % 2 else torus(nx + 2, ny + 2, rng, jitter=0.01)
    f = split_some_quads(f, rng, split)
    isl = _islands(f, n_islands, seed) if n_islands else None
    v, f, isl = shuffle_mesh(v, f, rng, isl)
    assert roundtrip_exact(v, f, mode=mode, face_island=isl)
    tokens, report = encode_with_report(v, f, mode=mode, face_island=isl)
    starts = _strip_starts(tokens)
    assert len(starts) == report.strips and starts[0] == 1
    assert ((tokens[starts + 1] >= vocab.C2_OFFSET) & (tokens[starts + 1] < vocab.C3_OFFSET)).all()
    assert (tokens[starts + 2] >= vocab.C3_OFFSET).all()
    n_uv = int(((tokens >= vocab.C1UV_OFFSET) & (tokens < vocab.C2_OFFSET)).sum())
    assert n_uv == (report.cleanup.islands if isl is not None else 0)


@pytest.mark.parametrize("name", sorted(PROCEDURAL))
@pytest.mark.parametrize("mode", ["tri", "quad"])
def test_roundtrip_is_exact_on_procedural_meshes_with_and_without_islands(name, mode):
    v, f = PROCEDURAL[name]()
    assert roundtrip_exact(v, f, mode=mode)
    assert roundtrip_exact(v, f, mode=mode, face_island=_islands(f, 4))


def test_encode_is_deterministic_and_does_not_modify_inputs():
    v, f = _mixed_torus(3)
    v0, f0 = v.copy(), f.copy()
    a = encode(v, f, mode="quad", face_island=_islands(f, 3))
    b = encode(v.copy(), f.copy(), mode="quad", face_island=_islands(f, 3))
    assert a.dtype == np.int32 and np.array_equal(a, b)
    assert np.array_equal(v, v0) and np.array_equal(f, f0)


# ---------------------------------------------------------------- structure of sequences


def _strip_starts(tokens):
    t = np.asarray(tokens)
    return np.flatnonzero((t >= vocab.C1T_OFFSET) & (t < vocab.C2_OFFSET))


@pytest.mark.parametrize("mode", ["tri", "quad"])
def test_every_strip_start_is_a_marker_followed_by_full_c2_and_c3(mode):
    v, f = _mixed_torus(5)
    tokens, report = encode_with_report(v, f, mode=mode, face_island=_islands(f, 3))
    assert tokens[0] == vocab.BOS and tokens[-1] == vocab.EOS
    starts = _strip_starts(tokens)
    assert len(starts) == report.strips > 1
    assert tokens[1] >= vocab.C1T_OFFSET and tokens[1] < vocab.C2_OFFSET  # the sequence opens a strip
    for s in starts:
        assert vocab.C2_OFFSET <= tokens[s + 1] < vocab.C3_OFFSET
        assert vocab.C3_OFFSET <= tokens[s + 2] < vocab.NUM_LEVEL_TOKENS


def test_c1uv_appears_once_per_island_and_never_without_uv_mode():
    v, f = torus(10, 8)
    isl = (np.arange(len(f)) * 7) % 5  # 5 islands, scattered faces
    tokens = encode(v, f, mode="quad", face_island=isl)
    n_uv = int(((tokens >= vocab.C1UV_OFFSET) & (tokens < vocab.C2_OFFSET)).sum())
    assert n_uv == 5
    plain = encode(v, f, mode="quad")
    assert not ((plain >= vocab.C1UV_OFFSET) & (plain < vocab.C2_OFFSET)).any()
    decoded = decode(tokens, mode="quad")
    assert len(np.unique(decoded.face_island)) == 5


def test_islands_are_visited_bottom_up():
    v, f = grid(6, 6)
    centre_x = v[f].mean(axis=1)[:, 0]  # islands are bands of x; then x becomes the vertical axis
    v = v[:, [1, 2, 0]]
    isl = np.digitize(centre_x, [1.5, 3.5])
    rng = np.random.default_rng(0)
    relabel = rng.permutation(3)
    tokens = encode(v, f, mode="quad", face_island=relabel[isl])
    decoded = decode(tokens, mode="quad")
    # The decoded island ids follow sequence order; their lowest vertex height must increase.
    lows = [
        decoded.cells[decoded.faces[decoded.face_island == i][:, :4].ravel()][:, 2].min() for i in range(3)
    ]
    assert lows == sorted(lows) and len(set(lows)) == 3


def test_prefix_sharing_emits_c3_only_for_a_vertex_sharing_c1_and_c2():
    # Cells: the box is [0, 511] in x and z, flat in y (→ q_y = 256, so c1 = 8 for x < 128).
    v = np.array([[0, 0, 0], [1, 0, 0], [511, 0, 0], [0, 0, 511]], float)
    f = np.array([[0, 1, 2]])
    tokens = encode(v, f).tolist()
    c3 = lambda x: vocab.C3_OFFSET + x  # noqa: E731
    assert tokens == [
        vocab.BOS,
        vocab.C1T_OFFSET + 8,
        vocab.C2_OFFSET + 0,
        c3(0),
        c3(1),  # same c1 and c2 → C3 only
        vocab.C1GEO_OFFSET + 11,  # x = 511 → a = 3, b = 7, c = 15
        vocab.C2_OFFSET + 7,
        c3(15),
        vocab.EOS,
    ]


def test_quad_sequence_decoded_as_triangles_splits_each_quad_along_v1_v2():
    v, f = _mixed_torus(7)
    tokens = encode(v, f, mode="quad")
    as_quads = decode(tokens, mode="quad", weld="all")
    as_tris = decode(tokens, mode="tri", weld="all")
    expected = []
    for face in as_quads.faces:
        if face[3] >= 0:  # quad (v0, v1, v3, v2) → triangles (v0, v1, v2) and (v1, v2, v3)
            v0, v1, v3, v2 = face
            expected += [sorted((v0, v1, v2)), sorted((v1, v2, v3))]
        else:
            expected.append(sorted(face[:3]))
    got = sorted(sorted(t[:3]) for t in as_tris.faces.tolist())
    assert got == sorted(map(list, expected))
    assert np.array_equal(as_quads.vertices, as_tris.vertices)


def test_tri_mode_decoding_alternates_winding_within_a_strip():
    v, f = torus(6, 4)
    decoded = decode(encode(v, f, mode="tri"), mode="tri", weld="all")
    mesh = trimesh.Trimesh(decoded.vertices, decoded.faces[:, :3], process=False)
    strips = decoded.face_strip
    # Within a strip consecutive faces share an edge traversed in opposite directions.
    for a in range(len(strips) - 1):
        if strips[a] != strips[a + 1]:
            continue
        fa, fb = mesh.faces[a].tolist(), mesh.faces[a + 1].tolist()
        ea = {(fa[i], fa[(i + 1) % 3]) for i in range(3)}
        eb = {(fb[i], fb[(i + 1) % 3]) for i in range(3)}
        assert any((y, x) in ea for x, y in eb) and not (ea & eb)


# ---------------------------------------------------------------- bad / unusual inputs


def test_bad_inputs_raise_value_errors_naming_the_problem():
    v, f = torus(4, 4)
    with pytest.raises(ValueError, match="NaN"):
        bad = v.copy()
        bad[3, 1] = np.nan
        encode(bad, f)
    with pytest.raises(ValueError, match="outside"):
        encode(v, f + 100)
    with pytest.raises(ValueError, match="outside"):
        encode(v, np.array([[0, -1, 2]]))
    with pytest.raises(ValueError, match="shape"):
        encode(v, f[:, :2])
    with pytest.raises(ValueError, match="mode"):
        encode(v, f, mode="hex")
    with pytest.raises(ValueError, match="face_island"):
        encode(v, f, face_island=np.zeros(3))
    with pytest.raises(ValueError, match="integer vertex indices"):
        encode(v, f + 0.5)
    with pytest.raises(ValueError, match="integer vertex indices"):
        encode(v, np.array([["a", "b", "c"]]))
    with pytest.raises(ValueError, match="vertices must be numbers"):
        encode([["x", 0, 0]] * 3, [[0, 1, 2]])
    assert np.array_equal(encode(v, f.astype(np.float64)), encode(v, f))  # integral floats are fine


def test_empty_faces_encode_to_bos_eos():
    v, _ = torus(4, 4)
    tokens, report = encode_with_report(v, np.zeros((0, 3), np.int64))
    assert (
        tokens.tolist() == [vocab.BOS, vocab.EOS] and report.cleanup.faces_encoded == 0 and not report.clean
    )


def test_degenerate_and_duplicate_faces_are_dropped_and_counted():
    v, f = torus(5, 4)
    extra = np.array(
        [
            [0, 0, 1, -1],  # < 3 distinct corners
            [0, 1, 0, 2],  # a corner repeats non-consecutively
            [2, 1, 0, -1],  # a new, valid triangle
            list(f[3]),  # exact duplicate quad
            [0, 0, 1, 5],  # consecutive repeat → becomes the triangle (0, 1, 5)
        ]
    )
    faces = np.concatenate([f, extra])
    _, rep = encode_with_report(v, faces, mode="quad")
    assert rep.cleanup.faces_dropped_degenerate == 2
    assert rep.cleanup.faces_dropped_duplicate == 1  # the repeated quad
    assert rep.cleanup.faces_encoded == len(f) + 2 and not rep.clean
    tokens_clean = encode(v, f, mode="quad")
    assert encode_with_report(v, np.concatenate([f, f[:2]]), mode="quad")[0].tolist() == tokens_clean.tolist()


def test_vertices_sharing_a_cell_are_merged_first():
    v, f = torus(6, 5)
    v2 = np.concatenate([v, v])  # every vertex duplicated (same cell, different index)
    f2 = f.copy()
    f2[::2] += len(v)  # half the faces use the copies
    t, rep = encode_with_report(v2, f2, mode="quad")
    assert rep.cleanup.vertices_merged == len(v)
    assert np.array_equal(t, encode(v, f, mode="quad"))


def test_non_manifold_edges_encode_and_round_trip():
    v, f = fin()
    for mode in ("tri", "quad"):
        assert roundtrip_exact(v, f, mode=mode)


# ---------------------------------------------------------------- decoding robustness


@SETTINGS
@given(
    tokens=st.lists(
        st.one_of(st.integers(-5, 4810), st.integers(0, 191), st.integers(-(2**70), 2**70)),
        max_size=300,
    ),
    mode=st.sampled_from(["tri", "quad"]),
    weld=st.sampled_from(["island", "all"]),
)
def test_decode_never_raises_and_returns_in_range_faces(tokens, mode, weld):
    d = decode(tokens, mode=mode, weld=weld)
    assert d.faces.dtype == np.int32 and d.faces.shape[1] == 4
    assert d.vertices.dtype == np.float32 and d.vertices.shape == (len(d.cells), 3)
    assert len(d.face_island) == len(d.face_strip) == len(d.faces)
    if len(d.faces):
        assert d.faces[:, :3].min() >= 0 and d.faces.max() < len(d.vertices)
        assert np.all((d.faces[:, 3] == -1) | (d.faces[:, 3] >= 0))
    assert d.tokens_discarded >= 0


@SETTINGS
@given(
    tokens=st.lists(
        st.one_of(
            st.integers(0, 191),
            st.integers(192, 210),
            st.integers(704, 720),
            st.sampled_from([vocab.BOS, vocab.PAD, vocab.EOS, -1, 9999]),
        ),
        max_size=200,
    ),
    mode=st.sampled_from(["tri", "quad"]),
)
def test_decode_matches_the_reference_state_machine(tokens, mode):
    d = decode(tokens, mode=mode)
    faces, face_strip, face_island, unused = ref_decode(tokens, mode)
    got = [tuple(tuple(d.cells[i]) for i in face if i >= 0) for face in d.faces]
    assert got == [tuple(c for _, c in face) for face in faces]
    assert d.face_strip.tolist() == compact(face_strip)
    assert d.face_island.tolist() == compact(face_island)
    assert d.tokens_unused == unused


def test_decode_reads_an_iterator_as_its_sequence_and_refuses_an_unknown_mode_or_weld():
    v, f = torus(6, 4)
    tokens = encode(v, f, mode="quad")
    want = decode(tokens, mode="quad")
    for container in (iter(tokens.tolist()), (int(t) for t in tokens), tokens[None, :]):
        got = decode(container, mode="quad")
        assert np.array_equal(got.faces, want.faces) and got.tokens_invalid == 0
    assert decode(np.array([True, False, True])).tokens_invalid == 3  # booleans are no token ids
    assert decode([vocab.BOS, True, 5]).tokens_invalid == 1  # in a list too (NumPy makes True a 1)
    # A typo used to decode silently in the default: "quads" gave triangles.
    with pytest.raises(ValueError, match="mode must be 'tri' or 'quad', got 'quads'"):
        decode(tokens, mode="quads")
    with pytest.raises(ValueError, match="weld must be 'island' or 'all'"):
        decode(tokens, mode="quad", weld="none")


def test_encode_refuses_island_labels_that_do_not_sort_with_a_value_error():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float64)
    with pytest.raises(ValueError, match="face_island labels must be comparable"):
        encode(v, [[0, 1, 2], [0, 2, 3]], face_island=np.array([None, 1], dtype=object))


def test_normalize_keeps_huge_coordinates_finite_or_refuses_a_box_that_overflows():
    big = np.array([[1e308, 0, 0], [1.7e308, 1e307, 0], [1.5e308, 0, 1e307]])
    out = normalize_vertices(big)  # (lo + hi) / 2 would overflow to inf and collapse every vertex
    assert np.isfinite(out).all() and np.isclose(np.ptp(out, axis=0).max(), 1.0)
    with pytest.raises(ValueError, match="too large"):
        normalize_vertices(np.array([[-1.7e308, 0, 0], [1.7e308, 0, 0]]))


def test_decode_discards_orphans_superseded_markers_and_ignores_pad_and_after_eos():
    c1t, c1, c2, c3 = vocab.C1T_OFFSET, vocab.C1GEO_OFFSET, vocab.C2_OFFSET, vocab.C3_OFFSET
    seq = [vocab.BOS, c3 + 1, c2 + 1, c1t + 0, c1t + 1, vocab.PAD, c2 + 0, c3 + 0, c3 + 1, c3 + 2, 5000, -7]
    seq += [c1 + 0, c2 + 1, c3 + 3, vocab.EOS, c3 + 4]
    d = decode(seq, mode="tri")
    assert d.num_decoded_vertices == 4  # (c1=1,c2=0,c3=0..2) and (c1=0,c2=1,c3=3)
    assert d.tokens_unused == 3  # orphan C3, orphan C2, superseded C1t
    assert d.tokens_invalid == 2 and d.tokens_ignored == 2 and d.tokens_after_eos == 1
    assert len(d.faces) == 2 and set(d.face_strip.tolist()) == {0}


def test_decode_of_truncated_sequence_keeps_complete_faces():
    v, f = torus(8, 6)
    tokens = encode(v, f, mode="tri")
    full = decode(tokens, mode="tri")
    cut = decode(tokens[: len(tokens) // 2], mode="tri")
    full_set = {tuple(r) for r in canonical_faces(full.faces, cell_keys(full.cells)).tolist()}
    cut_set = {tuple(r) for r in canonical_faces(cut.faces, cell_keys(cut.cells)).tolist()}
    assert 0 < len(cut_set) < len(full_set) and cut_set <= full_set


def test_weld_island_keeps_seams_split_and_weld_all_merges_them():
    v, f = torus(8, 6)
    isl = (np.arange(len(f)) // 12) % 4
    tokens = encode(v, f, mode="quad", face_island=isl)
    by_island = decode(tokens, mode="quad", weld="island")
    merged = decode(tokens, mode="quad", weld="all")
    assert len(merged.vertices) == len(v) < len(by_island.vertices)


# ---------------------------------------------------------------- orientation, stats


@pytest.mark.parametrize("mode", ["tri", "quad"])
def test_to_mesh_repair_gives_consistent_outward_winding_on_closed_meshes(mode):
    v, f = _mixed_torus(11) if mode == "quad" else _icosphere()
    tokens = encode(v, f, mode=mode, face_island=_islands(f, 3))
    mesh = decode(tokens, mode=mode).to_mesh(repair=True)
    tm = trimesh.Trimesh(mesh.vertices, mesh.triangles(), process=True)  # weld the seams for the check
    assert tm.is_winding_consistent and tm.volume > 0


def test_orient_faces_flips_an_inward_closed_mesh_and_keeps_open_components_consistent():
    v, f = _icosphere()
    f4 = np.concatenate([f[:, ::-1], np.full((len(f), 1), -1)], axis=1)  # all inward
    out = orient_faces(f4, v)
    assert trimesh.Trimesh(v, out[:, :3], process=False).volume > 0
    gv, gf = grid(4, 3)
    rng = np.random.default_rng(0)
    flipped = gf.copy()
    flip = rng.random(len(gf)) < 0.5
    flipped[flip] = gf[flip][:, ::-1]
    fixed = orient_faces(flipped, gv)
    normals = trimesh.Trimesh(gv, fixed[:, [0, 1, 2]], process=False).face_normals[:, 2]
    assert np.all(normals > 0) or np.all(normals < 0)


def test_sequence_and_mesh_stats_count_levels_strips_and_islands():
    v, f = torus(6, 5)
    tokens = encode(v, f, mode="quad", face_island=_islands(f, 2))
    s = mesh_stats(tokens, len(f))
    t = tokens[1:-1]
    assert s["tokens"] == len(tokens) and s["level_tokens"] == len(t)
    assert s["c1_tokens"] == int((t < vocab.C2_OFFSET).sum())
    assert np.isclose(s["frac_c1"] + s["frac_c2"] + s["frac_c3"], 1.0)
    assert s["islands"] == 2 and s["strips"] == len(_strip_starts(tokens))
    assert np.isclose(s["comp_rate"], len(tokens) / (9 * len(f)))
    assert sequence_stats([])["islands"] == 0
