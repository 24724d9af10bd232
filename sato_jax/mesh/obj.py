"""The one Wavefront OBJ parser, and the readers built on it.

`read_obj` keeps what every user needs: positions, triangles and quads as they are (larger polygons
fan-triangulated from their first corner, in place), per-corner ``vt`` indices, the ``vt``
coordinates on request, and each face's ``g`` / ``o`` group. `sato_jax.mesh.load_mesh` turns it
into a `Mesh` (UV islands from the vt indices); `read_obj_uv` gives the artist UV layout as
triangles; `obj_group_islands` gives island ids from the groups. Failures raise `MeshLoadError`
naming the file, the line and the reason; a malformed face is skipped and counted instead
(`ObjData.skipped_faces`). Lines are read when they start with v / f / g / o (`\\` continues a line).
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from sato_jax.mesh.topology import uv_islands
from sato_jax.mesh.triangulate import triangulate_faces
from sato_jax.mesh.types import MeshLoadError


@dataclasses.dataclass(frozen=True)
class ObjData:
    """A parsed OBJ.

    vertices:        (N, 3) float64 `v` positions.
    faces:           (F, 4) int64 0-based vertex ids, -1 in the last column for triangles.
    faces_vt:        (F, 4) int64 0-based `vt` ids per corner, -1 for a corner without one (and padding).
    face_group:      (F,) int64 group id: groups numbered in the order they first hold a face; faces
                     before any `g`/`o` line form a group of their own.
    uvs:             (M, 2) float64 `vt` coordinates (u, v), or None unless read with uvs=True.
    any_vt:          whether any face corner has a vt index.
    missing_vt_line: line number of the first face with a corner without vt index, or None.
    skipped_faces:   how many `f` records were malformed and skipped (see `first_skip`).
    first_skip:      "line N: reason" of the first skipped face, or "" when none was skipped.
    """

    vertices: np.ndarray
    faces: np.ndarray
    faces_vt: np.ndarray
    face_group: np.ndarray
    uvs: np.ndarray | None
    any_vt: bool
    missing_vt_line: int | None
    skipped_faces: int = 0
    first_skip: str = ""


class _BadFace(ValueError):
    """One malformed `f` record: skipped and counted, never fatal on its own."""


def _resolve(index: int, count: int, what: str) -> int:
    """OBJ 1-based / negative-relative index → 0-based (range checked later for positives)."""
    if index > 0:
        return index - 1
    if index < 0 and count + index >= 0:
        return count + index
    raise _BadFace(f"{what} index {index} is invalid ({count} defined so far)")


def _logical_lines(text: str):
    """(line number, line) with `\\`-continued lines joined (numbered by their first line)."""
    pending, first = None, 0
    for lineno, line in enumerate(text.splitlines(), 1):
        if pending is not None:
            line, lineno = pending + " " + line, first
            pending = None
        if line.rstrip().endswith("\\"):
            pending, first = line.rstrip()[:-1], lineno
            continue
        yield lineno, line
    if pending is not None:
        yield first, pending


def _first_bad_number(values: list[str]) -> int:
    for i, value in enumerate(values):
        try:
            float(value)
        except ValueError:
            return i
    return 0


def read_obj(path, *, uvs: bool = False) -> ObjData:
    """Parse an OBJ file (see `ObjData`); uvs=True also converts the `vt` coordinates.

    Tolerant the way trimesh is, but never silently: a malformed face (fewer than 3 corners, a bad
    corner, an index that is 0 or out of range) is skipped and counted in `skipped_faces`, with
    the first one's line and reason in `first_skip`; `vt` indices in a file without `vt` records
    mean "no UVs"; lines ending in `\\` continue on the next line. Raises MeshLoadError (file,
    line, reason) for an unreadable file, a vertex with fewer than 3 coordinates or one that is not
    a number (or a vt with fewer than 2 / a bad value when uvs=True): a bad vertex would shift
    every later index.
    """
    path = pathlib.Path(path)
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError as err:
        raise MeshLoadError(path, f"cannot read file: {err}") from err
    coords: list[str] = []
    v_lines: list[int] = []
    uv_coords: list[str] = []
    vt_lines: list[int] = []
    n_v = n_vt = 0
    corner_v: list[int] = []
    corner_vt: list[int] = []
    face_size: list[int] = []
    face_group: list[int] = []
    face_line: list[int] = []
    group_ids: dict[str | None, int] = {}
    group: str | None = None  # faces before any g/o line form their own group
    skipped, skip_line, skip_reason = 0, 0, ""
    numbered = _logical_lines(text) if "\\" in text else enumerate(text.splitlines(), 1)
    for lineno, line in numbered:
        if not line or line[0] not in "vfgo":
            continue
        parts = line.split()
        if not parts:
            continue
        tag = parts[0]
        if tag == "v":
            if len(parts) < 4:
                raise MeshLoadError(path, f"line {lineno}: vertex needs 3 coordinates")
            coords.extend(parts[1:4])
            v_lines.append(lineno)
            n_v += 1
        elif tag == "vt":
            if uvs:
                if len(parts) < 3:
                    raise MeshLoadError(path, f"line {lineno}: texture coordinate needs 2 values")
                uv_coords.extend(parts[1:3])
                vt_lines.append(lineno)
            n_vt += 1
        elif tag == "f":
            fv: list[int] = []
            fvt: list[int] = []
            try:
                if len(parts) < 4:
                    raise _BadFace(f"face needs at least 3 corners, got {len(parts) - 1}")
                for corner in parts[1:]:
                    fields = corner.split("/")
                    try:
                        vi = int(fields[0])
                        vti = int(fields[1]) if len(fields) > 1 and fields[1] else None
                    except ValueError:
                        raise _BadFace(f"bad face corner {corner!r}") from None
                    fv.append(_resolve(vi, n_v, "vertex"))
                    fvt.append(-1 if vti is None else _resolve(vti, n_vt, "texture coordinate"))
            except _BadFace as err:
                skipped += 1
                if not skip_reason:
                    skip_line, skip_reason = lineno, str(err)
                continue
            corner_v.extend(fv)
            corner_vt.extend(fvt)
            face_size.append(len(fv))
            face_line.append(lineno)
            face_group.append(group_ids.setdefault(group, len(group_ids)))
        elif tag in ("g", "o"):
            group = " ".join(parts[1:]) or "default"
    try:
        vertices = np.array(coords, dtype=np.float64).reshape(-1, 3)
    except ValueError:
        bad = _first_bad_number(coords)
        raise MeshLoadError(
            path, f"line {v_lines[bad // 3]}: bad vertex coordinate {coords[bad]!r}"
        ) from None
    try:
        uv = np.array(uv_coords, dtype=np.float64).reshape(-1, 2) if uvs else None
    except ValueError:
        bad = _first_bad_number(uv_coords)
        raise MeshLoadError(
            path, f"line {vt_lines[bad // 2]}: bad texture coordinate {uv_coords[bad]!r}"
        ) from None
    cv = np.asarray(corner_v, np.int64)
    cvt = np.asarray(corner_vt, np.int64)
    size = np.asarray(face_size, np.int64)
    lines = np.asarray(face_line, np.int64)
    groups = np.asarray(face_group, np.int64)
    if n_vt == 0:
        cvt = np.full_like(cvt, -1)  # vt indices without any vt record: the file has no UVs
    owner = np.repeat(np.arange(len(size)), size)  # face of each corner
    bad_v = np.zeros(len(size), bool)
    bad_vt = np.zeros(len(size), bool)
    np.logical_or.at(bad_v, owner, cv >= n_v)
    np.logical_or.at(bad_vt, owner, cvt >= n_vt)
    bad = bad_v | bad_vt
    if bad.any():
        f = int(np.flatnonzero(bad)[0])
        corners = slice(int(size[:f].sum()), int(size[: f + 1].sum()))
        if bad_v[f]:
            reason = f"face references vertex {int(cv[corners].max()) + 1} but only {n_v} are defined"
        else:
            reason = f"face references texture coordinate {int(cvt[corners].max()) + 1} but only {n_vt} exist"
        if not skip_reason or int(lines[f]) < skip_line:  # report the earliest skipped face
            skip_line, skip_reason = int(lines[f]), reason
        skipped += int(bad.sum())
        keep_corner = ~bad[owner]
        cv, cvt, owner = cv[keep_corner], cvt[keep_corner], owner[keep_corner]
        size, lines, groups = size[~bad], lines[~bad], groups[~bad]
    any_vt = bool((cvt >= 0).any())
    missing = np.zeros(len(size), bool)
    np.logical_or.at(missing, np.repeat(np.arange(len(size)), size), cvt < 0)
    missing_vt_line = int(lines[np.flatnonzero(missing)[0]]) if missing.any() else None
    faces, faces_vt, polygon = _polygons_to_faces(cv, cvt, size)
    return ObjData(
        vertices=vertices,
        faces=faces,
        faces_vt=faces_vt,
        face_group=groups[polygon],
        uvs=uv,
        any_vt=any_vt,
        missing_vt_line=missing_vt_line,
        skipped_faces=skipped,
        first_skip=f"line {skip_line}: {skip_reason}" if skip_reason else "",
    )


def _polygons_to_faces(corner_v, corner_vt, size):
    """Flat polygon corners → (F, 4) faces, (F, 4) vt indices (-1 padded) and (F,) source polygon;
    polygons with > 4 corners become fans (p0, p_k, p_k+1) in place, keeping input order."""
    start = np.cumsum(size) - size
    small = size <= 4
    # Rows for triangles/quads: gather up to 4 corners, pad the 4th for triangles.
    s_start, s_size = start[small], size[small]
    cols = np.arange(4)[None, :]
    gather = s_start[:, None] + np.minimum(cols, s_size[:, None] - 1)
    pad = cols >= s_size[:, None]
    small_v = np.where(pad, -1, corner_v[gather]) if len(s_start) else np.zeros((0, 4), np.int64)
    small_vt = np.where(pad, -1, corner_vt[gather]) if len(s_start) else np.zeros((0, 4), np.int64)
    # Fans for larger polygons.
    big = np.flatnonzero(~small)
    n_tri = size[big] - 2
    fan_src = np.repeat(big, n_tri)
    k = np.arange(n_tri.sum()) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri) + 1
    base = start[fan_src]
    idx = np.stack([base, base + k, base + k + 1, base], axis=1)
    fan_v = corner_v[idx] if len(idx) else np.zeros((0, 4), np.int64)
    fan_vt = corner_vt[idx] if len(idx) else np.zeros((0, 4), np.int64)
    if len(idx):
        fan_v[:, 3] = -1
        fan_vt[:, 3] = -1
    src = np.concatenate([np.flatnonzero(small), fan_src])
    order = np.argsort(src, kind="stable")
    faces = np.concatenate([small_v, fan_v])[order]
    faces_vt = np.concatenate([small_vt, fan_vt])[order]
    return faces.astype(np.int64), faces_vt.astype(np.int64), src[order]


def read_obj_uv(path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """An OBJ's own (artist) UV layout, fan-triangulated from each face's first corner.

    Returns (vertices (N, 3) float64, triangles (T, 3) int64, uvs (M, 2) float64,
    uv_triangles (T, 3) int64, triangle_island (T,) int64 — islands connected through edges whose
    corners share position and vt indices, `load_mesh`'s face_island per triangle). Raises
    MeshLoadError naming the file when `read_obj` does, a face corner has no vt index or there is
    no face.
    """
    obj = read_obj(path, uvs=True)
    if obj.missing_vt_line is not None:
        raise MeshLoadError(
            path, f"line {obj.missing_vt_line}: face needs >= 3 corners, each with a vt index"
        )
    if len(obj.faces) == 0:
        skipped = (
            f" (all {obj.skipped_faces} malformed; first: {obj.first_skip})" if obj.skipped_faces else ""
        )
        raise MeshLoadError(path, f"no faces with texture coordinates{skipped}")
    triangles, src = triangulate_faces(obj.faces)
    uv_triangles = triangulate_faces(obj.faces_vt)[0]
    island = uv_islands(obj.faces, obj.faces_vt)[src]
    return obj.vertices, triangles, obj.uvs, uv_triangles, island


def obj_group_islands(path, num_faces: int | None = None) -> np.ndarray:
    """Island id per face from an OBJ's `g` / `o` lines, in `load_mesh`'s face order (a polygon of
    more than 4 corners is one fan face per triangle, in place). Ids follow the order in which
    groups first hold a face; faces before any `g`/`o` line form a group of their own.

    Returns (F,) int64. Raises MeshLoadError naming the file when `read_obj` does, or when
    `num_faces` is given and differs from the number of faces found.
    """
    groups = read_obj(path).face_group
    if num_faces is not None and len(groups) != num_faces:
        raise MeshLoadError(path, f"found {len(groups)} faces for groups but the mesh has {num_faces}")
    return groups
