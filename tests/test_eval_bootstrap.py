"""Paired bootstrap interval of a difference of medians (sato_jax.eval.bootstrap)."""

from __future__ import annotations

import numpy as np
import pytest

from sato_jax.eval.bootstrap import paired_median_difference_ci


def test_a_constant_shift_gives_a_zero_width_interval_at_the_shift():
    base = np.random.default_rng(0).random(48)
    assert paired_median_difference_ci(base + 0.25, base, resamples=500) == pytest.approx((0.25, 0.25))


def test_the_interval_is_seeded_contains_the_estimate_and_narrows_with_more_items():
    rng = np.random.default_rng(1)
    small_a, small_b = rng.random(48) + 0.1, rng.random(48)
    low, high = paired_median_difference_ci(small_a, small_b, seed=3)
    assert (low, high) == paired_median_difference_ci(small_a, small_b, seed=3)
    assert (low, high) != paired_median_difference_ci(small_a, small_b, seed=4)
    assert low < np.median(small_a) - np.median(small_b) < high
    big_a, big_b = rng.random(4800) + 0.1, rng.random(4800)
    big_low, big_high = paired_median_difference_ci(big_a, big_b, seed=3)
    assert big_high - big_low < (high - low) / 3
    assert big_low < np.median(big_a) - np.median(big_b) < big_high


def test_pairs_stay_together():
    # second = first - 0.1 item by item, but the spread of first is huge: resampling the two
    # independently would give a wide interval; paired resampling keeps the difference exact-ish.
    first = np.random.default_rng(2).random(49) * 100
    low, high = paired_median_difference_ci(first, first - 0.1, resamples=300)
    assert low == pytest.approx(0.1) and high == pytest.approx(0.1)


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="same length"):
        paired_median_difference_ci([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="finite"):
        paired_median_difference_ci([1.0, np.nan], [1.0, 2.0])
    with pytest.raises(ValueError, match="resamples"):
        paired_median_difference_ci([1.0], [1.0], resamples=0)
