"""The position covariance's scale from the validation missions' NEES: its mean over 2, times the predictive factor
that a mean of few outages' NEES calls for on a new outage."""

import numpy as np
import pandas as pd
import pytest

from stbeamsnet.navigation.consistency import MIN_DOF, between_missions_factor, mean_scale, predictive_factor
from stbeamsnet.navigation.outages import outage_names


def test_the_factor_is_satterthwaites_by_hand_and_noise_draws_that_repeat_their_outage_add_nothing():
    # Two outages of NEES 1 and 3: mean 2, variance 2, two effective rows, nu = 2 * 4 * 2 / 2 = 8, 8 / 6.
    alone = predictive_factor(np.array([[1.0], [3.0]]), np.array(["a", "b"]))
    assert alone == pytest.approx([8 / 6])
    # Each repeated by a second draw: four rows, still two outages' worth of information.
    repeated = predictive_factor(np.array([[1.0], [1.0], [3.0], [3.0]]), np.array(["a", "a", "b", "b"]))
    assert repeated == pytest.approx([8 / 6])
    # Told apart as four outages, the same rows would claim nu = 2 * 4 * 4 / (4 / 3) = 24.
    assert predictive_factor(np.array([[1.0], [1.0], [3.0], [3.0]]), np.array(["a", "b", "c", "d"])) == pytest.approx(
        [24 / 22]
    )


def test_a_nees_that_does_not_vary_needs_no_factor_and_a_wild_one_is_held_at_the_fewest_degrees_of_freedom():
    assert predictive_factor(np.full((6, 2), 2.0), np.arange(6).astype(str)) == pytest.approx([1.0, 1.0])
    wild = predictive_factor(np.array([[0.0], [0.0], [0.0], [100.0]]), np.arange(4).astype(str))
    assert wild == pytest.approx([MIN_DOF / (MIN_DOF - 2)])


def test_the_scale_makes_a_new_outages_mean_nees_about_2_where_the_plain_mean_leaves_it_too_high():
    # A filter whose NEES on each outage is its own error level (a chi-square, shared by the outage's noise draws)
    # times a chi-square of 2: the scale from 6 validation outages, scored on 6 new ones, many times over.
    rng = np.random.default_rng(0)
    K, draws, L = 6, 5, 3
    names = np.repeat(np.arange(K), draws).astype(str)
    plain, scaled = [], []
    for _ in range(2000):
        val, test = ((rng.chisquare(2, (K, 1, L)) / 2 * rng.chisquare(2, (K, draws, L))).reshape(-1, L) for _ in "vt")
        plain.append(test.mean(axis=0) / (val.mean(axis=0) / 2))
        scaled.append(test.mean(axis=0) / mean_scale([val], [names]))
    assert np.mean(plain) > 2.4  # 2 E[F(2, nu)] of the plain mean's few degrees of freedom
    assert np.mean(scaled) == pytest.approx(2.0, abs=0.25)


def test_missions_that_differ_by_a_factor_of_4_give_exp_of_half_their_log_variance_and_one_mission_gives_1():
    # Mission a's NEES is 1 at every outage, b's 4: no sampling spread, tau^2 = (log 4)^2 / 2, over n = 2 missions.
    names = np.array(["a:0", "a:1", "a:2", "b:0", "b:1", "b:2"])
    nees = np.array([[1.0, 1.0]] * 3 + [[4.0, 4.0]] * 3)
    assert between_missions_factor(nees, names) == pytest.approx([np.exp(np.log(4) ** 2 / 4)] * 2)
    assert between_missions_factor(nees[:3], names[:3]) == pytest.approx([1.0, 1.0])
    # Two missions whose outages differ only as a consistent filter's do: tau^2 is about 0.
    rng = np.random.default_rng(1)
    alike = rng.chisquare(2, (200, 3))
    many = np.array([f"{'ab'[i % 2]}:{i}" for i in range(200)])
    assert between_missions_factor(alike, many) == pytest.approx([1.0] * 3, abs=0.03)


def test_with_missions_of_their_own_level_the_factor_brings_a_new_missions_mean_nees_back_to_about_2():
    # Each mission's NEES is its level (log-normal, sd 0.6 about 1) times a consistent filter's: the scale from two
    # validation missions of 6 outages x 5 draws, scored on a new mission, many times over.
    rng = np.random.default_rng(2)
    K, draws, L, tau = 6, 5, 2, 0.6
    names = np.array([f"{m}:{k}" for m in "vw" for k in range(K) for _ in range(draws)])

    def mission() -> np.ndarray:
        level = np.exp(rng.normal(0.0, tau))
        return (level * rng.chisquare(2, (K, 1, L)) / 2 * rng.chisquare(2, (K, draws, L))).reshape(-1, L)

    without, scaled = [], []
    for _ in range(3000):
        val, test = np.concatenate([mission(), mission()]), mission()
        scale = mean_scale([val], [names])
        without.append(test.mean(axis=0) / (scale / between_missions_factor(val, names)))
        scaled.append(test.mean(axis=0) / scale)
    assert np.mean(without) > 2.25  # exp(tau^2 / 2) = 1.2 above what the outages' sampling alone calls for
    # tau^2 from one pair of missions is itself noisy (one degree of freedom), so some excess is left: 2.15 here.
    assert np.mean(scaled) - 2.0 < 0.5 * (np.mean(without) - 2.0)
    assert np.mean(scaled) == pytest.approx(2.0, abs=0.2)


def test_a_long_outage_tables_rows_are_named_by_mission_so_that_two_validation_missions_are_told_apart():
    # Two missions' long outages of 3 steps, two outages and two draws each, as the train stage writes them.
    rows = [(m, k, d, s) for m in ("Trajectory2", "Trajectory3") for k in (0, 1) for d in (0, 1) for s in (1, 2, 3)]
    table = pd.DataFrame(rows, columns=["mission", "outage", "draw", "step"])
    names = outage_names(table)
    assert names.tolist() == [f"Trajectory{m}:{k}" for m in (2, 3) for k in (0, 1) for _ in (0, 1)]
    # Mission 3's NEES four times mission 2's: the scale takes the factor of their spread, which one mission lacks.
    nees = np.where(np.char.startswith(names.astype(str), "Trajectory3"), 8.0, 2.0)[:, None] * np.ones((1, 3))
    both, alone = mean_scale([nees], [names]), mean_scale([nees[:4]], [names[:4]])
    assert both == pytest.approx(5.0 / 2 * predictive_factor(nees, names) * np.exp(np.log(4) ** 2 / 4))
    assert alone == pytest.approx(np.ones(3))
