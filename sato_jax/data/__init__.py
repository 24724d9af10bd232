"""Mesh data: the Mesh type, file loading, surface sampling (no jax/grain imports here)."""

from sato_jax.data.mesh import Mesh, MeshLoadError, triangulate_faces
from sato_jax.data.mesh_io import MESH_SUFFIXES, load_mesh

__all__ = ["MESH_SUFFIXES", "Mesh", "MeshLoadError", "load_mesh", "triangulate_faces"]
