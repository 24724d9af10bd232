"""The condition point cloud for generation: from a mesh file, a PLY point cloud or an NPY array.

Points are returned in the token frame the model was trained in (SPEC §2.1 / the data pipeline):
bounding-box centre at the origin, longest side 1, with unit normals.
"""

from __future__ import annotations

import pathlib
import sys

import numpy as np

from sato_jax.mesh import (
    MESH_SUFFIXES,
    MeshLoadError,
    has_area,
    load_mesh,
    normalize_vertices,
    sample_surface,
    skipped_faces_note,
)

POINT_SUFFIXES = (".npy", ".ply")


class ConditionInputError(ValueError):
    """The --input file cannot give a condition point cloud; the message names the file and why."""


def _normalize_cloud(path, xyz: np.ndarray, normals: np.ndarray) -> np.ndarray:
    if len(xyz) == 0:
        raise ConditionInputError(f"{path}: the point cloud is empty")
    if not (np.isfinite(xyz).all() and np.isfinite(normals).all()):
        raise ConditionInputError(f"{path}: points or normals contain NaN or inf")
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    if (length < 1e-12).any():
        raise ConditionInputError(f"{path}: {int((length < 1e-12).sum())} normals have zero length")
    if float(np.ptp(xyz, axis=0).max()) <= 0.0:
        raise ConditionInputError(
            f"{path}: all {len(xyz)} points coincide (a cloud of zero extent has no shape)"
        )
    return np.concatenate([normalize_vertices(xyz), normals / length], axis=1)


def _subsample(cloud: np.ndarray, num_points: int, rng: np.random.Generator) -> np.ndarray:
    if len(cloud) <= num_points:
        return cloud
    return cloud[np.sort(rng.choice(len(cloud), num_points, replace=False))]


def _read_npy(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
    try:
        arr = np.load(path, allow_pickle=False)
    except Exception as err:  # noqa: BLE001 - np.load raises several types for a bad file
        raise ConditionInputError(
            f"{path}: not a readable .npy array ({type(err).__name__}: {err})"
        ) from None
    if arr.ndim != 2 or arr.shape[1] != 6 or arr.dtype.kind not in "fiu":
        raise ConditionInputError(
            f"{path}: expected a numeric [P, 6] array of xyz + normal, got {arr.dtype} {arr.shape}"
        )
    arr = arr.astype(np.float64)
    return arr[:, :3], arr[:, 3:]


def _ply_vertex_fields(loaded) -> dict[str, np.ndarray]:
    """The PLY's per-vertex properties by name: trimesh keeps a binary PLY's as one structured array
    and an ASCII PLY's as a dict of columns."""
    data = loaded.metadata.get("_ply_raw", {}).get("vertex", {}).get("data", {})
    if isinstance(data, np.ndarray) and data.dtype.names:
        return {name: data[name] for name in data.dtype.names}
    return dict(data) if isinstance(data, dict) else {}


NORMAL_NEIGHBOURS = 16  # k of the kNN normal estimate for a PLY cloud without normals


def estimate_normals(xyz: np.ndarray, k: int = NORMAL_NEIGHBOURS) -> np.ndarray:
    """(P, 3) unit normals of a point cloud: PCA of each point's k nearest neighbours (the
    eigenvector of the smallest eigenvalue), oriented consistently by propagation along a minimum
    spanning tree of the kNN graph (Hoppe et al. 1992), each connected part started at its point
    farthest from the centroid with the normal pointing away from the centroid."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
    from scipy.spatial import cKDTree

    xyz = np.asarray(xyz, np.float64)
    n = len(xyz)
    k = max(1, min(k, n - 1))
    _, nbr = cKDTree(xyz).query(xyz, k=k + 1)
    nbr = nbr.reshape(n, -1)
    local = xyz[nbr] - xyz[nbr].mean(axis=1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("pki,pkj->pij", local, local))
    normals = vecs[:, :, 0]
    # kNN graph weighted by how far from parallel neighbouring normals are (small = propagate first).
    rows, cols = np.repeat(np.arange(n), nbr.shape[1]), nbr.reshape(-1)
    keep = rows != cols
    rows, cols = rows[keep], cols[keep]
    weight = 1.0 + 1e-9 - np.abs(np.einsum("ij,ij->i", normals[rows], normals[cols]))
    graph = coo_matrix((weight, (rows, cols)), shape=(n, n)).tocsr()
    graph = graph.maximum(graph.T)
    tree = minimum_spanning_tree(graph)
    tree = tree.maximum(tree.T)
    centre = xyz.mean(axis=0)
    far = np.linalg.norm(xyz - centre, axis=1)
    _, part = connected_components(tree, directed=False)
    for c in np.unique(part):
        members = np.flatnonzero(part == c)
        seed = int(members[np.argmax(far[members])])
        if normals[seed] @ (xyz[seed] - centre) < 0:
            normals[seed] = -normals[seed]
        order, parent = breadth_first_order(tree, seed, directed=False)
        for i in order[1:]:
            if normals[i] @ normals[parent[i]] < 0:
                normals[i] = -normals[i]
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def _read_ply_cloud(path: pathlib.Path, warn):
    """(xyz, normals) of a PLY without faces (normals estimated when it has none); None when the
    PLY is a mesh."""
    import trimesh

    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as err:  # noqa: BLE001
        raise ConditionInputError(f"{path}: trimesh could not read it: {type(err).__name__}: {err}") from None
    if not isinstance(loaded, trimesh.points.PointCloud):
        return None
    xyz = np.asarray(loaded.vertices, np.float64).reshape(-1, 3)
    fields = _ply_vertex_fields(loaded)
    if all(name in fields for name in ("nx", "ny", "nz")):
        normals = np.stack(
            [np.asarray(fields[n], np.float64).reshape(-1) for n in ("nx", "ny", "nz")], axis=1
        )
        return xyz, normals
    if len(xyz) < 3 or not np.isfinite(xyz).all():
        return xyz, np.zeros_like(xyz)  # _normalize_cloud says what is wrong
    warn(
        f"warning: {path}: the PLY point cloud has no normals (nx, ny, nz); estimated them from "
        f"{NORMAL_NEIGHBOURS} nearest neighbours (PCA, oriented outward by propagation)"
    )
    return xyz, estimate_normals(xyz)


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)


def load_condition_points(path, num_points: int, seed: int = 0, warn=_stderr) -> np.ndarray:
    """(P, 6) float32 xyz + unit normal in the token frame, P = ``num_points`` (or fewer for a cloud).

    A mesh (.obj/.glb/.gltf/.ply with faces/.stl/.off) is sampled area-weighted with normals
    (seeded); a cloud (.npy [P, 6], binary or ASCII PLY with nx/ny/nz) is normalized and, if
    larger, subsampled. A PLY cloud without normals gets `estimate_normals`, and an OBJ whose
    malformed face records the reader skipped is sampled without them, each said by one
    ``warn(line)`` (default: stderr). Raises ConditionInputError naming the file for anything unusable.
    """
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise ConditionInputError(f"{path}: {'a directory, not a file' if path.is_dir() else 'no such file'}")
    if num_points < 1:
        raise ConditionInputError(f"num_points must be >= 1, got {num_points}")
    rng = np.random.default_rng(seed)
    cloud = None
    if suffix == ".npy":
        cloud = _read_npy(path)
    elif suffix == ".ply":
        cloud = _read_ply_cloud(path, warn)
    elif suffix not in MESH_SUFFIXES:
        known = ", ".join(sorted(set(MESH_SUFFIXES + POINT_SUFFIXES)))
        raise ConditionInputError(f"{path}: unsupported input type {suffix!r} (supported: {known})")
    if cloud is not None:
        return _subsample(_normalize_cloud(path, *cloud), num_points, rng).astype(np.float32)
    try:
        mesh = load_mesh(path)
    except MeshLoadError as err:
        raise ConditionInputError(str(err)) from None
    skipped = skipped_faces_note(path, mesh.skipped_faces, mesh.first_skip)
    if skipped:
        warn(f"warning: {skipped}")
    vertices = normalize_vertices(mesh.vertices)
    if not has_area(vertices, mesh.faces):  # all faces degenerate: no surface to sample a cloud from
        raise ConditionInputError(
            f"{path}: the mesh has no surface (all {len(mesh.faces)} faces have zero area)"
        )
    xyz, normals = sample_surface(vertices, mesh.faces, num_points, rng)
    return np.concatenate([xyz, normals], axis=1).astype(np.float32)
