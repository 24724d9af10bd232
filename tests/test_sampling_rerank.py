"""Best-of-K selection (``sato_jax.sampling.rerank``): the candidate nearest to the input cloud wins."""

from __future__ import annotations

import numpy as np
import pytest

from sato_jax.data.procedural import generate as procedural_mesh
from sato_jax.mesh import Mesh, sample_surface
from sato_jax.sampling.rerank import cloud_chamfer, pick_nearest


def _scaled(mesh: Mesh, factor: float) -> Mesh:
    return Mesh(mesh.vertices * factor, mesh.faces, mesh.face_island)


def test_the_mesh_the_cloud_came_from_is_picked_over_scaled_copies_and_failed_decodes():
    mesh = procedural_mesh("rounded_box", 0)
    cloud = sample_surface(mesh.vertices, mesh.faces, 2048, np.random.default_rng(1))[0]
    flat = Mesh(np.zeros((3, 3)), np.array([[0, 1, 2, -1]]), np.zeros(1, np.int64))  # no area
    candidates = [None, _scaled(mesh, 0.8), flat, mesh, _scaled(mesh, 1.15)]
    pick, distances = pick_nearest(cloud, candidates, num_samples=4096, seed=3)
    assert pick == 3
    assert np.isinf(distances[0]) and np.isinf(distances[2])
    assert distances[3] < min(distances[1], distances[4]) and distances[3] < 0.02
    # A candidate's distance depends on its own index and the seed only, not on its neighbours.
    _, alone = pick_nearest(cloud, candidates[:4], num_samples=4096, seed=3)
    np.testing.assert_array_equal(alone, distances[:4])


def test_when_every_candidate_failed_the_first_is_returned():
    mesh = procedural_mesh("rounded_box", 0)
    cloud = mesh.vertices
    assert pick_nearest(cloud, [None, None])[0] == 0
    assert pick_nearest(cloud, [None])[0] == 0
    assert np.isinf(cloud_chamfer(cloud, None, 10, np.random.default_rng(0)))
    with pytest.raises(ValueError, match="at least one candidate"):
        pick_nearest(cloud, [])
    with pytest.raises(ValueError, match="num_samples"):
        pick_nearest(cloud, [mesh], num_samples=0)
