"""Point encoder pieces: farthest-point sampling, the fixed subset, Fourier features."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from sato_jax.model.encoder import farthest_point_indices, fixed_subset, fourier_features


def _rand(shape, seed=0):
    return jnp.asarray(np.random.default_rng(seed).normal(size=shape), jnp.float32)


def test_farthest_point_sampling_picks_the_extremes_first():
    xyz = jnp.asarray([[[0, 0, 0], [0.1, 0, 0], [1, 0, 0], [0.5, 0, 0], [0, 2, 0]]], jnp.float32)
    idx = np.asarray(farthest_point_indices(xyz, 3))[0]
    assert idx.tolist() == [0, 4, 2]


def test_fixed_subset_is_deterministic_and_distinct():
    a, b = fixed_subset(100, 10, seed=3), fixed_subset(100, 10, seed=3)
    assert np.array_equal(a, b) and len(set(a.tolist())) == 10 and a.max() < 100


def test_fourier_features_shape_and_raw_input_first():
    pts = _rand((2, 5, 6), 8)
    feats = fourier_features(pts, 8)
    assert feats.shape == (2, 5, 6 * 17)
    np.testing.assert_allclose(feats[..., :6], pts)
