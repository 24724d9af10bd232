"""The condition point cloud for generation: from a mesh file, a PLY point cloud or an NPY array.

Points are returned in the token frame the model was trained in (SPEC §2.1 / the data pipeline):
bounding-box centre at the origin, longest side 1, with unit normals.
"""

from __future__ import annotations

import pathlib

import numpy as np

from sato_jax.data.points import sample_surface
from sato_jax.mesh import MESH_SUFFIXES, MeshLoadError, load_mesh, normalize_vertices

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


def _read_ply_cloud(path: pathlib.Path):
    """(xyz, normals) of a PLY without faces; None when the PLY is a mesh."""
    import trimesh

    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as err:  # noqa: BLE001
        raise ConditionInputError(f"{path}: trimesh could not read it: {type(err).__name__}: {err}") from None
    if not isinstance(loaded, trimesh.points.PointCloud):
        return None
    data = loaded.metadata.get("_ply_raw", {}).get("vertex", {}).get("data", {})
    if not all(name in data for name in ("nx", "ny", "nz")):
        raise ConditionInputError(
            f"{path}: the PLY point cloud has no normals (vertex properties nx, ny, nz)"
        )
    normals = np.stack([np.asarray(data[n], np.float64).reshape(-1) for n in ("nx", "ny", "nz")], axis=1)
    return np.asarray(loaded.vertices, np.float64), normals


def load_condition_points(path, num_points: int, seed: int = 0) -> np.ndarray:
    """(P, 6) float32 xyz + unit normal in the token frame, P = ``num_points`` (or fewer for a cloud).

    A mesh (.obj/.glb/.gltf/.ply with faces/.stl/.off) is sampled area-weighted with normals
    (seeded); a cloud (.npy [P, 6], PLY with nx/ny/nz) is normalized and, if larger, subsampled.
    Raises ConditionInputError naming the file for anything unusable.
    """
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise ConditionInputError(f"{path}: no such file")
    if num_points < 1:
        raise ConditionInputError(f"num_points must be >= 1, got {num_points}")
    rng = np.random.default_rng(seed)
    cloud = None
    if suffix == ".npy":
        cloud = _read_npy(path)
    elif suffix == ".ply":
        cloud = _read_ply_cloud(path)
    elif suffix not in MESH_SUFFIXES:
        known = ", ".join(sorted(set(MESH_SUFFIXES + POINT_SUFFIXES)))
        raise ConditionInputError(f"{path}: unsupported input type {suffix!r} (supported: {known})")
    if cloud is not None:
        return _subsample(_normalize_cloud(path, *cloud), num_points, rng).astype(np.float32)
    try:
        mesh = load_mesh(path)
    except MeshLoadError as err:
        raise ConditionInputError(str(err)) from None
    vertices = normalize_vertices(mesh.vertices)
    xyz, normals = sample_surface(vertices, mesh.faces, num_points, rng)
    return np.concatenate([xyz, normals], axis=1).astype(np.float32)
