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


def test_cross_head_groups_keep_the_parameters_outputs_and_gradients_of_the_encoder():
    """encoder.cross_head_groups > 1 projects and normalises the points inside each head group's
    scan step: the same parameter tree (a checkpoint of either loads into the other), the same
    condition tokens and the same gradients, for every query sampling."""
    import dataclasses

    import flax.linen as nn
    import jax

    from sato_jax.model.config import EncoderConfig
    from sato_jax.model.encoder import PointEncoder

    points = _rand((2, 64, 6), 3)
    for sampling in ("fps", "random", "learned"):
        cfg = EncoderConfig(width=32, heads=4, num_latents=8, num_layers=1, query_sampling=sampling)
        encoders = {g: PointEncoder(dataclasses.replace(cfg, cross_head_groups=g)) for g in (1, 4)}
        params = encoders[1].init(jax.random.PRNGKey(1), points)
        assert jax.tree.structure(encoders[4].init(jax.random.PRNGKey(1), points)) == jax.tree.structure(
            params
        )
        d_out = _rand((2, 8, 32), 4)
        runs = {}
        for groups, encoder in encoders.items():
            out, vjp = jax.jit(lambda p, encoder=encoder: jax.vjp(lambda p: encoder.apply(p, points), p))(
                params
            )
            runs[groups] = (out, vjp(d_out))
        np.testing.assert_allclose(runs[4][0], runs[1][0], atol=1e-5, err_msg=sampling)
        for got, want in zip(jax.tree.leaves(runs[4][1]), jax.tree.leaves(runs[1][1]), strict=True):
            np.testing.assert_allclose(got, want, atol=1e-5, rtol=1e-5, err_msg=sampling)
        point_grad = nn.unbox(runs[4][1][0])["params"]["point_proj"]["kernel"]
        assert float(jnp.abs(point_grad).sum()) > 0, sampling  # the fused projection is trained
