"""Read an OBJ's own texture coordinates (artist UVs) and measure their distortion.

`sato_jax.data.load_mesh` keeps only the islands the `vt` indices imply; this reader keeps the
coordinates too, so a ground-truth mesh's artist layout can be scored like an unwrap (the paper's
"Ground Truth" row of Table 7). Polygons are fan-triangulated from their first corner (SPEC §2.3).
"""

from __future__ import annotations

import pathlib

import numpy as np

from sato_jax.data import MeshLoadError
from sato_jax.data.mesh_io import uv_islands
from sato_jax.eval.distortion import UVDistortion, uv_distortion


def _index(token: str, count: int, what: str, path: pathlib.Path, lineno: int) -> int:
    value = int(token)
    index = value - 1 if value > 0 else count + value
    if value == 0 or not 0 <= index < count:
        raise MeshLoadError(
            path, f"line {lineno}: {what} index {value} out of range ({count} defined so far)"
        )
    return index


def read_obj_uv(
    path: str | pathlib.Path,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Parse `v`, `vt` and `f` lines of an OBJ.

    Returns (vertices (N, 3) float64, triangles (T, 3) int64, uvs (M, 2) float64,
    uv_triangles (T, 3) int64, triangle_island (T,) int64 — islands connected through edges whose
    corners share position and vt indices). Raises MeshLoadError naming the file when it cannot be
    read, a face corner has no vt index, an index is out of range or there is no face.
    """
    path = pathlib.Path(path)
    try:
        text = path.read_text(errors="replace")
    except OSError as err:
        raise MeshLoadError(path, f"cannot read file: {err}") from err
    vertices, uvs, tris, uv_tris = [], [], [], []
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        try:
            if parts[0] == "v":
                vertices.append([float(x) for x in parts[1:4]])
            elif parts[0] == "vt":
                uvs.append([float(x) for x in parts[1:3]])
            elif parts[0] == "f":
                fields = [c.split("/") for c in parts[1:]]
                if len(fields) < 3 or any(len(f) < 2 or not f[1] for f in fields):
                    raise MeshLoadError(path, f"line {lineno}: face needs >= 3 corners, each with a vt index")
                v = [_index(f[0], len(vertices), "vertex", path, lineno) for f in fields]
                t = [_index(f[1], len(uvs), "texture coordinate", path, lineno) for f in fields]
                for k in range(1, len(v) - 1):
                    tris.append((v[0], v[k], v[k + 1]))
                    uv_tris.append((t[0], t[k], t[k + 1]))
        except ValueError as err:
            raise MeshLoadError(path, f"line {lineno}: {err}") from err
    if not tris:
        raise MeshLoadError(path, "no faces with texture coordinates")
    triangles = np.array(tris, dtype=np.int64)
    uv_triangles = np.array(uv_tris, dtype=np.int64)
    pad = np.full((len(triangles), 1), -1, dtype=np.int64)
    island = uv_islands(np.hstack([triangles, pad]), np.hstack([uv_triangles, pad]))
    return (
        np.array(vertices, dtype=np.float64),
        triangles,
        np.array(uvs, dtype=np.float64),
        uv_triangles,
        island,
    )


def artist_uv_distortion(path: str | pathlib.Path) -> UVDistortion:
    """Table 7 distortion of an OBJ's own UV layout (per-island normalization, area-weighted medians)."""
    vertices, triangles, uvs, uv_triangles, island = read_obj_uv(path)
    return uv_distortion(vertices, triangles, uvs, uv_triangles, island)


def obj_group_islands(path: str | pathlib.Path, num_faces: int | None = None) -> np.ndarray:
    """Island id per face from an OBJ's `g` / `o` lines, in `load_mesh`'s face order (a polygon of
    more than 4 corners is one fan face per triangle, in place). Ids follow the order in which
    groups first hold a face; faces before any `g`/`o` line form a group of their own.

    Returns (F,) int64. Raises MeshLoadError naming the file when it cannot be read or when
    `num_faces` is given and differs from the number of faces found.
    """
    path = pathlib.Path(path)
    try:
        text = path.read_text(errors="replace")
    except OSError as err:
        raise MeshLoadError(path, f"cannot read file: {err}") from err
    ids: dict[str | None, int] = {}
    current: str | None = None  # faces before any g/o line form their own group
    out: list[int] = []
    for line in text.splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] in ("g", "o"):
            current = " ".join(parts[1:]) or "default"
        elif parts[0] == "f":
            corners = len(parts) - 1
            out.extend([ids.setdefault(current, len(ids))] * (corners - 2 if corners > 4 else 1))
    if num_faces is not None and len(out) != num_faces:
        raise MeshLoadError(path, f"found {len(out)} faces for groups but the mesh has {num_faces}")
    return np.array(out, dtype=np.int64)
