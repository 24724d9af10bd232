"""Mesh records and ArrayRecord shards round-trip; corrupt bytes give a clear error."""

import numpy as np
import pytest

from sato_jax.data.procedural import generate
from sato_jax.data.records import (
    list_shards,
    mesh_to_record,
    read_records,
    record_to_mesh,
    shard_name,
    write_shard,
)
from sato_jax.data.sources import ArrayRecordSource
from sato_jax.mesh import Mesh, MeshLoadError, normalize_vertices


def test_record_round_trip_keeps_topology_and_normalizes_vertices():
    mesh = generate("torus", 1)
    back, source = record_to_mesh(mesh_to_record(mesh, "a/b.obj"))
    assert source == "a/b.obj"
    assert np.array_equal(back.faces, mesh.faces) and np.array_equal(back.face_island, mesh.face_island)
    np.testing.assert_allclose(back.vertices, normalize_vertices(mesh.vertices), atol=1e-7)
    lo, hi = back.vertices.min(0), back.vertices.max(0)
    np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-7)
    assert np.isclose((hi - lo).max(), 1.0, atol=1e-6)


def test_record_without_islands_round_trips_as_none():
    mesh = generate("cylinder", 0)
    back, _ = record_to_mesh(mesh_to_record(Mesh(mesh.vertices, mesh.faces, None)))
    assert back.face_island is None


def test_corrupt_record_raises_mesh_load_error():
    with pytest.raises(MeshLoadError, match="not a mesh record"):
        record_to_mesh(b"definitely not npz")


def test_shards_write_and_read_back_in_order(tmp_path):
    meshes = [generate(f, 0) for f in ("torus", "gear", "stairs")]
    write_shard(
        str(tmp_path / shard_name(0, 2)), [mesh_to_record(m, str(i)) for i, m in enumerate(meshes[:2])]
    )
    write_shard(str(tmp_path / shard_name(1, 2)), [mesh_to_record(meshes[2], "2")])
    shards = list_shards(str(tmp_path))
    assert [s.rsplit("/", 1)[-1] for s in shards] == [shard_name(0, 2), shard_name(1, 2)]
    assert len(read_records(shards)) == 3
    source = ArrayRecordSource(str(tmp_path))
    assert len(source) == 3
    for i, m in enumerate(meshes):
        assert np.array_equal(source.load(i).faces, m.faces)


def test_list_shards_errors_name_the_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="no .*array_record"):
        list_shards(str(tmp_path))
    with pytest.raises(FileNotFoundError, match="nowhere"):
        list_shards(str(tmp_path / "nowhere"))
