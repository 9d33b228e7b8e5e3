"""The NEES bounds count independent outages: an outage's noise draws and seeds repeat its dynamics, so a
consistent filter's mean NEES over correlated rows varies more than over as many independent runs."""

import numpy as np
import pytest

from stbeamsnet.navigation.consistency import nees_bounds
from stbeamsnet.navigation.outages import track_scores


def consistent_tracks(rng, outages: int, rows: int, rho: float, L: int = 2) -> dict:
    """Return a track of a consistent filter (unit covariance, horizontal errors N(0, I)) through `outages`
    outages of `rows` rows each, the rows' errors correlated by rho within their outage."""
    shared = rng.standard_normal((outages, 1, L, 2))
    own = rng.standard_normal((outages, rows, L, 2))
    horizontal = (np.sqrt(rho) * shared + np.sqrt(1 - rho) * own).reshape(-1, L, 2)
    K = len(horizontal)
    return {
        "error": np.concatenate([horizontal, np.zeros((K, L, 1))], axis=2),
        "cov": np.broadcast_to(np.eye(3), (K, L, 3, 3)).copy(),
        "v_error": np.zeros((K, L, 3)),
        "speed_error": np.zeros((K, L)),
        "distance": np.ones((K, L)),
        "outage": np.repeat([f"Mission:{i}" for i in range(outages)], rows),
    }


def test_a_consistent_filters_mean_nees_over_correlated_rows_falls_inside_the_bounds_95_percent_of_the_time():
    rng = np.random.default_rng(0)
    inside, inside_if_independent, trials = 0, 0, 400
    for _ in range(trials):
        scores = track_scores(consistent_tracks(rng, outages=45, rows=9, rho=0.8), (2,))["2"]
        low, high = scores["nees_bounds"]
        inside += low <= scores["nees"] <= high
        low, high = nees_bounds(scores["outages"])  # the 405 rows taken as independent runs
        inside_if_independent += low <= scores["nees"] <= high
        assert 45 <= scores["independent_outages"] < 405
    assert 0.92 <= inside / trials <= 0.98
    assert inside_if_independent / trials < 0.75  # the rows' bounds would reject a consistent filter


def test_rows_of_independent_outages_count_each_and_repeated_rows_count_once():
    rng = np.random.default_rng(1)
    independent = track_scores(consistent_tracks(rng, outages=60, rows=1, rho=0.0), (1, 2))
    assert independent["2"]["independent_outages"] == pytest.approx(60)
    assert independent["2"]["nees_bounds"] == pytest.approx(nees_bounds(60))
    repeated = track_scores(consistent_tracks(rng, outages=60, rows=5, rho=1.0), (2,))["2"]
    assert repeated["outages"] == 300
    assert 50 <= repeated["independent_outages"] <= 61  # 300 rows, 60 outages' worth
    low, high = repeated["nees_bounds"]
    assert low < nees_bounds(300)[0] and high > nees_bounds(300)[1]
