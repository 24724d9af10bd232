"""Mesh records: the byte format of preprocessed ArrayRecord shards.

One record = one mesh, serialized as an uncompressed ``.npz`` (NumPy's own container, read
back with ``allow_pickle=False``) holding:

- ``vertices``    (N, 3) float32, normalized (bbox centre at the origin, longest side 1)
- ``faces``       (F, 4) int32, -1 in the last column for triangles
- ``face_island`` (F,) int32 — only when the source had UV islands
- ``source``      the source file path, UTF-8 bytes as uint8
"""

from __future__ import annotations

import io
import os
from collections.abc import Iterable, Sequence

import numpy as np

from sato_jax.mesh import Mesh, MeshLoadError, normalize_vertices

SHARD_SUFFIX = ".array_record"


def mesh_to_record(mesh: Mesh, source: str = "") -> bytes:
    """Serialize a mesh (vertices stored normalized, float32) to record bytes."""
    arrays = {
        "vertices": normalize_vertices(mesh.vertices).astype(np.float32),
        "faces": np.asarray(mesh.faces, np.int32),
        "source": np.frombuffer(source.encode("utf-8"), np.uint8),
    }
    if mesh.face_island is not None:
        arrays["face_island"] = np.asarray(mesh.face_island, np.int32)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def record_to_mesh(record: bytes) -> tuple[Mesh, str]:
    """Inverse of :func:`mesh_to_record` → (Mesh with float64 vertices / int64 faces, source path).

    Raises MeshLoadError('<record>', ...) for bytes that are not a mesh record.
    """
    try:
        with np.load(io.BytesIO(record), allow_pickle=False) as z:
            vertices = z["vertices"].astype(np.float64)
            faces = z["faces"].astype(np.int64)
            island = z["face_island"].astype(np.int64) if "face_island" in z.files else None
            source = z["source"].tobytes().decode("utf-8")
    except Exception as err:  # corrupt bytes: zipfile / KeyError / ValueError, all alike to us
        raise MeshLoadError("<record>", f"not a mesh record ({type(err).__name__}: {err})") from None
    return Mesh(vertices=vertices, faces=faces, face_island=island), source


def shard_name(index: int, count: int) -> str:
    return f"shard-{index:05d}-of-{count:05d}{SHARD_SUFFIX}"


def write_shard(path: str, records: Iterable[bytes]) -> int:
    """Write records to ``path`` atomically (temp file, then rename). Returns the record count."""
    from array_record.python.array_record_module import ArrayRecordWriter

    tmp = f"{path}.tmp-{os.getpid()}"
    # group_size:1 keeps every record separately addressable (fast random access for shuffling).
    writer = ArrayRecordWriter(tmp, "group_size:1")
    n = 0
    try:
        for record in records:
            writer.write(record)
            n += 1
    finally:
        writer.close()
    os.replace(tmp, path)
    return n


def list_shards(path: str) -> list[str]:
    """Sorted ``*.array_record`` files of a directory (or the file itself)."""
    if os.path.isfile(path):
        return [path]
    if not os.path.isdir(path):
        raise FileNotFoundError(f"data.path {path!r}: no such ArrayRecord file or directory")
    shards = sorted(os.path.join(path, f) for f in os.listdir(path) if f.endswith(SHARD_SUFFIX))
    if not shards:
        raise FileNotFoundError(f"data.path {path!r}: no *{SHARD_SUFFIX} shards in this directory")
    return shards


def read_records(paths: Sequence[str]):
    """A random-access Grain data source over the records of ``paths`` (len / getitem → bytes)."""
    import grain

    return grain.sources.ArrayRecordDataSource(list(paths))
