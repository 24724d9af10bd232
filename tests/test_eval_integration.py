"""Evaluation on tokenizer output: encode → decode keeps spot at the sampling floor and its islands."""

import numpy as np

from sato_jax.eval import mesh_metrics, unwrap, unwrap_distortion
from sato_jax.mesh import load_mesh
from sato_jax.tokenizer import decode, encode


def test_tokenizer_round_trip_of_spot_stays_near_the_sampling_floor(shared_meshes_dir):
    mesh = load_mesh(shared_meshes_dir / "spot_quadrangulated.obj")
    tokens = encode(mesh.vertices, mesh.faces, mode="quad", face_island=mesh.face_island)
    decoded = decode(tokens, mode="quad").to_mesh(repair=True)
    floor = mesh_metrics(mesh, mesh, num_points=30_000, seed=0)
    got = mesh_metrics(decoded, mesh, num_points=30_000, seed=0)
    # 512^3 quantization moves vertices by < 1/1024 of the box: far below the F1 threshold.
    assert got.cd < floor.cd * 1.15 and got.f1 > floor.f1 - 0.05 and got.nc > 0.99
    assert len(np.unique(decoded.face_island)) == len(np.unique(mesh.face_island)) == 13
    uv = unwrap_distortion(decoded, unwrap(decoded))
    reference = unwrap_distortion(mesh, unwrap(mesh))
    assert abs(uv.angle_distortion - reference.angle_distortion) < 0.02
