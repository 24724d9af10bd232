"""The Grain pipeline: determinism, sharding, resumable state, crop windows, rotation, points, bad files."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sato_jax.config import load_config
from sato_jax.data.pipeline import (
    crop_start,
    crop_window,
    example_id_dataset,
    make_dataset,
    make_example,
    rotate_z,
    split_ids,
)
from sato_jax.data.procedural import generate
from sato_jax.data.sources import DataError
from sato_jax.mesh import Mesh, normalize_vertices, triangulate_faces
from sato_jax.tokenizer import encode, vocab

TINY = [
    "data.source=procedural",
    "data.procedural.num_meshes=24",
    "data.window=64",
    "data.num_points=128",
    "data.batch_size=3",
    "data.filters.min_faces=100",
    "data.filters.max_faces=3000",
    "data.eval_fraction=0.25",
]


def _cfg(*extra):
    return load_config(None, overrides=[*TINY, *extra])


def _batches(it, n):
    return [next(it) for _ in range(n)]


def _assert_same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])


def _write_obj(path, mesh):
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in mesh.vertices]
    lines += ["f " + " ".join(str(i + 1) for i in row if i >= 0) for row in mesh.faces]
    path.write_text("\n".join(lines) + "\n")


# ----------------------------------------------------------------------------- contract & determinism
def test_batches_have_the_contract_shapes_and_dtypes():
    batch = next(make_dataset(_cfg().data, process_index=0, process_count=1))
    assert set(batch) == {"inputs", "targets", "loss_mask", "points", "example_id"}
    assert batch["inputs"].shape == batch["targets"].shape == batch["loss_mask"].shape == (3, 64)
    assert batch["inputs"].dtype == batch["targets"].dtype == np.int32
    assert batch["loss_mask"].dtype == bool
    assert batch["points"].shape == (3, 128, 6) and batch["points"].dtype == np.float32
    np.testing.assert_array_equal(batch["loss_mask"], batch["targets"] != vocab.PAD)


def test_same_seed_gives_identical_batches_and_another_seed_does_not():
    a = _batches(make_dataset(_cfg().data, process_index=0, process_count=1), 4)
    b = _batches(make_dataset(_cfg().data, process_index=0, process_count=1), 4)
    _assert_same(a, b)
    c = _batches(make_dataset(_cfg("data.seed=1").data, process_index=0, process_count=1), 4)
    assert any(not np.array_equal(x["inputs"], y["inputs"]) for x, y in zip(a, c))


def test_process_index_and_count_default_to_jax(monkeypatch):
    import jax

    # A process other than the only one: its defaults must be what jax says, not (0, 1).
    monkeypatch.setattr(jax, "process_index", lambda: 1)
    monkeypatch.setattr(jax, "process_count", lambda: 2)
    with (
        make_dataset(_cfg().data) as default,
        make_dataset(_cfg().data, process_index=1, process_count=2) as explicit,
        make_dataset(_cfg().data, process_index=0, process_count=1) as single,
    ):
        got = _batches(default, 2)
        _assert_same(got, _batches(explicit, 2))
        other = _batches(single, 2)
    # ... so they come from process 1's shard of the split, not from the single-process batches.
    shard = set(split_ids(24, 0.25)["train"][1::2].tolist())
    assert set(np.concatenate([b["example_id"] for b in got]).tolist()) <= shard
    assert any(not np.array_equal(a["example_id"], b["example_id"]) for a, b in zip(got, other))


def test_batch_size_defaults_to_global_batch_over_processes_and_must_divide():
    cfg = load_config(None, overrides=[*TINY, "data.batch_size=null", "train.batch_size=4"])
    it = make_dataset(cfg.data, global_batch_size=cfg.train.batch_size, process_index=1, process_count=2)
    assert next(it)["inputs"].shape[0] == 2
    with pytest.raises(ValueError, match="not divisible by process_count=3"):
        make_dataset(cfg.data, global_batch_size=cfg.train.batch_size, process_index=0, process_count=3)


def test_eval_every_with_an_empty_eval_split_is_refused_when_the_train_split_is_built():
    data = _cfg("data.eval_fraction=0").data
    make_dataset(data, process_index=0, process_count=1).close()  # eval off: fine
    with pytest.raises(DataError, match=r"train.eval_every=2 but the eval split is empty \(24 source items"):
        make_dataset(data, eval_every=2, process_index=0, process_count=1)


def test_a_packed_train_split_needs_the_pack_alignment():
    data = _cfg("data.pack=true").data
    with pytest.raises(ValueError, match="data.pack needs pack_align"):
        make_dataset(data, process_index=0, process_count=1)
    make_dataset(data, split="eval", process_index=0, process_count=1).close()  # eval is never packed


# ----------------------------------------------------------------------------- sharding
def test_process_shards_are_disjoint_cover_the_split_and_reshuffle_each_epoch():
    ids = split_ids(50, 0.1)
    assert not set(ids["train"]) & set(ids["eval"]) and len(ids["train"]) + len(ids["eval"]) == 50
    train = ids["train"]
    epochs = []
    for p in range(3):
        ds = example_id_dataset(train, split="train", seed=0, process_index=p, process_count=3)
        n = len(train[p::3])
        epochs.append(([ds[i] for i in range(n)], [ds[i] for i in range(n, 2 * n)]))
    first = [set(e[0]) for e in epochs]
    assert all(not first[i] & first[j] for i in range(3) for j in range(i + 1, 3)), "disjoint"
    assert set().union(*first) == set(train.tolist()), "together they cover the split"
    for e0, e1 in epochs:
        assert set(e0) == set(e1) and e0 != e1, "every epoch is the same set in a new order"


def test_eval_split_is_finite_and_every_process_gets_the_same_number_of_batches():
    cfg = _cfg("data.procedural.num_meshes=13")  # 4 eval items over 3 processes → 2 per process, padded
    runs = [list(make_dataset(cfg.data, split="eval", process_index=p, process_count=3)) for p in range(3)]
    assert [len(r) for r in runs] == [1, 1, 1]
    real_rows = sum(int(b["loss_mask"].any(axis=1).sum()) for r in runs for b in r)
    assert real_rows == len(split_ids(13, 0.25)["eval"])
    for r in runs:
        pad = ~r[0]["loss_mask"].any(axis=1)
        assert np.all(r[0]["inputs"][pad] == vocab.PAD)
    again = list(make_dataset(cfg.data, split="eval", process_index=0, process_count=3))
    _assert_same(runs[0], again)


# ----------------------------------------------------------------------------- checkpointable state
def test_restoring_a_saved_state_yields_exactly_the_batches_that_followed():
    it = make_dataset(_cfg().data, process_index=0, process_count=1)
    _batches(it, 9)  # crosses the first epoch boundary (18 training meshes / 3 per batch = 6 batches)
    state = it.get_state()
    following = _batches(it, 4)
    fresh = make_dataset(_cfg().data, process_index=0, process_count=1)
    fresh.set_state(state)
    _assert_same(following, _batches(fresh, 4))
    assert fresh.counts == it.counts


def test_iterator_state_round_trips_through_orbax_with_grain_checkpoint_handlers(tmp_path):
    import grain
    import orbax.checkpoint as ocp

    it = make_dataset(_cfg().data, process_index=0, process_count=1)
    _batches(it, 2)
    with ocp.CheckpointManager(str(tmp_path)) as mngr:
        mngr.save(1, args=ocp.args.Composite(data=grain.checkpoint.CheckpointSave(it)))
        mngr.wait_until_finished()
        following = _batches(it, 2)
        fresh = make_dataset(_cfg().data, process_index=0, process_count=1)
        mngr.restore(1, args=ocp.args.Composite(data=grain.checkpoint.CheckpointRestore(fresh)))
    _assert_same(following, _batches(fresh, 2))


# ----------------------------------------------------------------------------- crop windows
@settings(max_examples=30, deadline=None)
@given(length=st.integers(2, 200), window=st.integers(2, 64), seed=st.integers(0, 2**31))
def test_crop_window_is_a_contiguous_slice_with_masks_right_at_both_ends(length, window, seed):
    seq = np.concatenate(
        [[vocab.BOS], np.random.default_rng(seed).integers(0, 4800, length - 2), [vocab.EOS]]
    )
    start = crop_start(length, window, np.random.default_rng(seed))
    assert 0 <= start <= max(0, length - 1 - window)
    inputs, targets, mask = crop_window(seq, start, window)
    n_real = min(window, length - 1 - start)  # targets that exist in the sequence
    np.testing.assert_array_equal(inputs[:n_real], seq[start : start + n_real])
    np.testing.assert_array_equal(targets[:n_real], seq[start + 1 : start + 1 + n_real])
    assert mask[:n_real].all() and not mask[n_real:].any()
    assert np.all(targets[n_real:] == vocab.PAD)
    if start == 0:
        assert inputs[0] == vocab.BOS
    if length - 1 <= window:
        assert start == 0 and targets[length - 2] == vocab.EOS


def test_crop_start_reaches_both_ends_of_the_fully_inside_range():
    rng = np.random.default_rng(0)
    starts = {crop_start(20, 16, rng) for _ in range(200)}
    assert starts == {0, 1, 2, 3}  # 19 (input, target) pairs, windows of 16: starts 0..3


def test_crop_start_covers_every_position_evenly_bos_and_eos_included():
    # Issue target: L = 40,000, W = 9,216, 200,000 draws; a position counts as covered when it is an
    # input or a target of the window (s .. s+W).
    length, window, draws = 40_000, 9_216, 200_000
    rng = np.random.default_rng(0)
    starts = np.array([crop_start(length, window, rng) for _ in range(draws)])
    last = length - 1 - window
    assert starts.min() == 0 and starts.max() == last  # every window full: no PAD inside
    cover = np.zeros(length + 1, np.int64)
    np.add.at(cover, starts, 1)
    np.add.at(cover, starts + window + 1, -1)
    coverage = np.cumsum(cover)[:length]
    assert coverage.min() >= 0.9 * np.median(coverage)
    assert coverage[0] >= 0.9 * np.median(coverage) and coverage[-1] >= 0.9 * np.median(coverage)


def test_crop_start_is_deterministic_under_the_seed():
    a = [crop_start(5_000, 512, np.random.default_rng(11)) for _ in range(3)]
    b = [crop_start(5_000, 512, np.random.default_rng(11)) for _ in range(3)]
    assert a == b


# ----------------------------------------------------------------------------- rotation & points
def test_rotate_z_is_an_exact_quarter_turn():
    v = np.random.default_rng(0).normal(size=(50, 3))
    np.testing.assert_array_equal(rotate_z(v, 1), np.stack([-v[:, 1], v[:, 0], v[:, 2]], axis=1))
    np.testing.assert_array_equal(rotate_z(rotate_z(v, 1), 3), v)
    np.testing.assert_array_equal(rotate_z(rotate_z(v, 2), 2), v)
    np.testing.assert_array_equal(rotate_z(v, 0), v)
    angle = np.pi / 2
    ref = v @ np.array([[np.cos(angle), np.sin(angle), 0], [-np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    np.testing.assert_allclose(rotate_z(v, 1), ref, atol=1e-12)


def _distance_to_triangles(points, vertices, faces):
    """Distance from each point to the plane of its nearest-by-plane triangle containing it."""
    import trimesh

    tris, _ = triangulate_faces(faces)
    tm = trimesh.Trimesh(vertices, tris, process=False)
    _, dist, tri = trimesh.proximity.closest_point(tm, points)
    return dist, tm.face_normals[tri]


@pytest.mark.parametrize("family", ["stairs", "lathe"])
def test_example_points_lie_on_the_rotated_normalized_surface_with_unit_normals(family):
    mesh = generate(family, 4)
    for k_seed in range(4):
        example, info = make_example(
            mesh, np.random.SeedSequence([k_seed]), mode="quad", uv=False, window=64, num_points=256
        )
        frame = normalize_vertices(rotate_z(mesh.vertices, info.quarter_turns))
        pts = example["points"].astype(np.float64)
        dist, face_n = _distance_to_triangles(pts[:, :3], frame, mesh.faces)
        assert dist.max() < 1e-5
        np.testing.assert_allclose(np.linalg.norm(pts[:, 3:], axis=1), 1.0, atol=1e-5)
        assert np.all(np.einsum("ij,ij->i", pts[:, 3:], face_n) > 0.99), (
            "normal of the surface under the point"
        )
        # The tokens are those of the same rotated frame (points and tokens agree).
        np.testing.assert_array_equal(info.tokens, encode(frame, mesh.faces, mode="quad"))
        np.testing.assert_array_equal(example["inputs"], crop_window(info.tokens, info.start, 64)[0])


def test_all_four_rotations_occur_and_change_the_tokens():
    mesh = generate("stairs", 1)  # not symmetric under quarter turns
    seen = {}
    for s in range(40):
        _, info = make_example(
            mesh, np.random.SeedSequence([s]), mode="tri", uv=False, window=64, num_points=8
        )
        seen.setdefault(info.quarter_turns, info.tokens)
    assert set(seen) == {0, 1, 2, 3}
    assert len({t.tobytes() for t in seen.values()}) == 4


# ----------------------------------------------------------------------------- bad files
def test_directory_pipeline_counts_bad_files_by_reason_and_keeps_going(tmp_path):
    for i, fam in enumerate(["torus", "gear", "tube"]):
        _write_obj(tmp_path / f"good{i}.obj", generate(fam, i))
    (tmp_path / "empty.obj").write_text("")
    (tmp_path / "corrupt.obj").write_text("v 0 0 0\nf 1 2 banana\n")
    (tmp_path / "garbage.ply").write_bytes(b"\x00\x01 not a ply")
    box = generate("rounded_box", 0)
    a, b = box.faces[0, :2]  # a third face on the edge (a, b): a non-manifold "book" edge
    verts = np.vstack([box.vertices, [[5.0, 5.0, 5.0]]])
    faces = np.vstack([box.faces, [[a, b, box.num_vertices, -1]]])
    _write_obj(tmp_path / "nonmanifold.obj", Mesh(verts, faces))
    small = generate("uv_sphere", 0)
    small.faces = small.faces[:40]
    _write_obj(tmp_path / "small.obj", small)
    cfg = _cfg("data.source=directory", f"data.path={tmp_path}", "data.eval_fraction=0")
    it = make_dataset(cfg.data, process_index=0, process_count=1)
    batches = _batches(it, 4)
    assert all(b["loss_mask"].any(axis=1).all() for b in batches)
    counts = it.counts
    assert counts["accepted"] >= 12
    assert counts["unreadable"] >= 2 and counts["empty"] >= 1  # corrupt, garbage; empty (no faces)
    assert counts["non_manifold"] >= 1
    assert counts["too_few_faces"] >= 1


def test_faces_the_obj_reader_skipped_are_logged_naming_the_file_and_the_count(tmp_path, caplog):
    _write_obj(tmp_path / "good.obj", generate("torus", 0))
    with open(tmp_path / "good.obj", "a") as f:
        f.write("f 1 2\nf 1 2 99999\n")  # two malformed records: too few corners, no such vertex
    _write_obj(tmp_path / "clean.obj", generate("gear", 1))
    cfg = _cfg("data.source=directory", f"data.path={tmp_path}", "data.eval_fraction=0")
    with caplog.at_level("WARNING", logger="sato_jax.data.example_stream"):
        it = make_dataset(cfg.data, process_index=0, process_count=1)
        _batches(it, 2)  # 6 examples: both meshes read, the damaged one accepted
    said = [r.getMessage() for r in caplog.records if "malformed" in r.getMessage()]
    assert it.counts["accepted"] >= 2 and said
    assert all("good.obj: skipped 2 malformed face record(s) (first: line" in m for m in said), said
    assert not any("clean.obj" in m for m in said)


def test_a_source_where_every_mesh_is_rejected_raises_a_clear_error_instead_of_hanging(tmp_path):
    for i in range(3):
        (tmp_path / f"bad{i}.obj").write_text("not a mesh\n")
    cfg = _cfg("data.source=directory", f"data.path={tmp_path}", "data.eval_fraction=0")
    with pytest.raises(RuntimeError, match="rejected"):
        next(make_dataset(cfg.data, process_index=0, process_count=1))


# ----------------------------------------------------------------------------- worker processes
@pytest.mark.slow
def test_worker_processes_give_the_same_batches_as_in_process_loading(tmp_path):
    script = tmp_path / "run.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import numpy as np
            from sato_jax.config import load_config
            from sato_jax.data.pipeline import make_dataset

            if __name__ == "__main__":  # spawned workers re-import this file
                out = []
                for w in (0, 2):
                    cfg = load_config(None, overrides={TINY!r} + [f"data.worker_count={{w}}"])
                    it = make_dataset(cfg.data, process_index=0, process_count=1)
                    out.append([next(it) for _ in range(7)])  # 21 examples: past the 18-mesh epoch
                    state = it.get_state()
                    nxt = next(it)
                    fresh = make_dataset(cfg.data, process_index=0, process_count=1)
                    fresh.set_state(state)
                    got = next(fresh)
                    it.close()
                    fresh.close()
                    assert all(np.array_equal(nxt[k], got[k]) for k in nxt), "resume with workers"
                for a, b in zip(*out):
                    assert all(np.array_equal(a[k], b[k]) for k in a), "worker count changed the batches"
                print("SAME")
            """
        )
    )
    env = {**os.environ, "PYTHONPATH": os.getcwd(), "JAX_PLATFORMS": "cpu"}
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "SAME" in res.stdout
