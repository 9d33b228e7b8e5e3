import itertools
import math

import numpy as np
import pytest
from scipy import stats

from stbeamsnet.evaluation.missions import across_missions

RESAMPLES = 2000


def test_t_interval_is_the_students_t_one_over_missions():
    out = across_missions(np.array([1.0, 2.0, 3.0, 4.0, 5.0]), RESAMPLES, np.random.default_rng(0))
    # mean 3, sample std sqrt(2.5), so the standard error is sqrt(0.5); t_0.975 with 4 degrees of freedom
    half = stats.t.ppf(0.975, 4) * math.sqrt(0.5)
    assert out["t_ci"] == pytest.approx([3 - half, 3 + half], rel=1e-12)
    assert out["t_ci"] == pytest.approx([1.036757, 4.963243], abs=1e-6)
    assert out["mean_pct"] == 3.0 and out["missions"] == 5


def test_all_positive_gains_give_the_smallest_exact_p_and_mixed_signs_a_larger_one():
    positive = across_missions(np.array([1.0, 2.0, 3.0, 4.0, 5.0]), RESAMPLES, np.random.default_rng(0))
    assert positive["sign_flip_p"] == 2 / 32  # only all + and all - reach |mean| 3
    assert positive["sign_test_p"] == 0.0625 and positive["better"] == 5
    mixed = across_missions(np.array([1.0, -2.0, 3.0, 4.0, 5.0]), RESAMPLES, np.random.default_rng(0))
    # |sum| >= 11 needs the flipped magnitudes to sum to <= 2 or >= 13: 3 + 3 of the 32 patterns
    assert mixed["sign_flip_p"] == 6 / 32 > positive["sign_flip_p"]
    assert mixed["sign_test_p"] == pytest.approx(12 / 32) and mixed["better"] == 4


def test_up_to_twelve_missions_the_sign_flip_is_exact_and_draws_nothing():
    rng = np.random.default_rng(5)
    before = rng.bit_generator.state
    out = across_missions(np.arange(1.0, 13.0), RESAMPLES, rng)
    assert out["sign_flip_p"] == 2 / 2**12
    assert rng.bit_generator.state == before


def test_beyond_twelve_missions_random_sign_flips_approach_the_exact_p_and_repeat_with_the_seed():
    gains = np.random.default_rng(1).normal(0.4, 2.0, size=14)
    signs = np.array(list(itertools.product([1.0, -1.0], repeat=len(gains))))  # every one of the 2^14 patterns
    exact = np.mean(np.abs(signs @ gains) >= abs(gains.sum()) - 1e-9)
    first = across_missions(gains, RESAMPLES, np.random.default_rng(7))
    again = across_missions(gains, RESAMPLES, np.random.default_rng(7))
    assert first == again
    assert 0.02 < exact < 0.5 and first["sign_flip_p"] == pytest.approx(exact, abs=4 * math.sqrt(exact / RESAMPLES))


def test_one_mission_has_no_interval_and_no_evidence():
    out = across_missions(np.array([4.0]), RESAMPLES, np.random.default_rng(0))
    assert all(math.isnan(x) for x in out["t_ci"])
    assert out["sign_flip_p"] == 1.0 and out["sign_test_p"] == 1.0
    assert (out["missions"], out["better"], out["mean_pct"]) == (1, 1, 4.0)
