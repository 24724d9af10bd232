"""Tokenizer on the real meshes of ../shared/meshes: exact round trips and reference exactness."""

from __future__ import annotations

import pytest
from conftest import MISSING_MESHES, SHARED_MESHES, shared_mesh_params, shared_mesh_paths
from tokenizer_reference import ref_encode

from sato_jax.mesh import load_mesh
from sato_jax.tokenizer import encode, roundtrip_exact

_SKIP = pytest.mark.skipif(not shared_mesh_paths(), reason=MISSING_MESHES)


@_SKIP
@pytest.mark.parametrize("path", shared_mesh_params(), ids=lambda p: getattr(p, "name", "none"))
def test_roundtrip_is_exact_on_every_shared_mesh_in_both_modes_with_and_without_islands(path):
    mesh = load_mesh(path)
    for mode in ("tri", "quad"):
        assert roundtrip_exact(mesh.vertices, mesh.faces, mode=mode), mode
        if mesh.face_island is not None:
            assert roundtrip_exact(mesh.vertices, mesh.faces, mode=mode, face_island=mesh.face_island), mode


SMALL_REAL = [
    "avocado.obj",
    "kenney_lanternDouble.obj",
    "spot_control_mesh.obj",
    "spot_quadrangulated.obj",
    "mixedFaring.obj",
    "makehuman_hair_bob01.obj",
]


@_SKIP
@pytest.mark.parametrize("name", SMALL_REAL)
@pytest.mark.parametrize("mode", ["tri", "quad"])
def test_encode_matches_reference_encoder_on_small_real_meshes(name, mode):
    mesh = load_mesh(SHARED_MESHES / name)
    for islands in (None, mesh.face_island):
        got = encode(mesh.vertices, mesh.faces, mode=mode, face_island=islands).tolist()
        assert got == ref_encode(mesh.vertices, mesh.faces, mode, islands)
