"""MA-turn: the slopes of a known sway and heave are fitted back, no turn gives MA, and through an outage the
recursion adds up to the sway of the turn since it began."""

import numpy as np
import pytest

from stbeamsnet.evaluation.turn import TurnModel, can_fit, fit_turn, rate_change
from stbeamsnet.recursion import recursion

PER, N = 10, 3


def windows(rates: np.ndarray) -> np.ndarray:
    """Return IMU windows (K, I * PER, 9) whose gyro holds each interval's rates (K, I, 3) and whose other
    channels are noise."""
    K, I, _ = rates.shape
    imu = np.random.default_rng(1).normal(0, 0.5, (K, I * PER, 9))
    imu[:, :, 3:6] = np.repeat(rates, PER, axis=1)
    return imu


def test_the_slopes_of_a_known_sway_and_heave_are_fitted_back():
    rng = np.random.default_rng(0)
    rates = rng.normal(0, 0.05, (2000, N + 1, 3))
    imu = windows(rates)
    past = rng.normal([2.0, 0.0, 0.0], 0.3, (2000, N, 3))
    change = rates[:, -1] - rates[:, :-1].mean(axis=1)
    target = past.mean(axis=1) + rng.normal(0, 0.01, (2000, 3))
    target[:, 1] += -3.3 * change[:, 2]  # sway on the yaw rate, heave on the pitch rate, nothing else
    target[:, 2] += -2.3 * change[:, 1]
    turn = fit_turn({"imu": imu, "dvl_past": past, "target": target}, PER)
    assert turn.sway_m == pytest.approx(-3.3, rel=0.02) and turn.heave_m == pytest.approx(-2.3, rel=0.02)
    assert TurnModel.from_dict(turn.as_dict()) == turn
    forecast = turn({"imu": imu, "dvl_past": past})
    assert np.sqrt(np.mean((forecast - target) ** 2)) < 0.012  # to the noise left in the target
    assert np.sqrt(np.mean((past.mean(axis=1) - target) ** 2)) > 0.1  # where MA misses the turns


def test_no_turn_gives_ma_and_a_turn_begun_adds_its_whole_sway_at_every_step_of_an_outage():
    turn = TurnModel(sway_m=-3.0, heave_m=-2.0, per=PER)
    steady = windows(np.full((4, N + 1, 3), 0.02))
    past = np.random.default_rng(2).normal(1.0, 0.2, (4, N, 3))
    assert np.array_equal(turn({"imu": steady, "dvl_past": past}), past.mean(axis=1))
    # An outage of 8 steps whose first interval begins a turn: the yaw rate steps by 0.05 rad/s and stays.
    L, v0, before, after = 8, np.array([2.0, 0.1, 0.0]), 0.01, 0.06
    rates = np.full((L + N, 3), before)
    rates[N:, 2] = after  # interval j of the outage is rates[N + j]
    imu = np.stack([np.repeat(rates[j : j + N + 1], PER, axis=0) for j in range(L)])
    imu = np.concatenate([imu[..., :3] * 0, imu, imu[..., :3] * 0], axis=2)
    forecasts, _ = recursion(turn, imu, np.tile(v0, (L, N, 1)), np.arange(L))
    expected = v0 + np.array([0.0, -3.0 * (after - before), 0.0])
    assert np.allclose(forecasts, expected, atol=1e-12)


def test_a_window_of_one_interval_has_no_ma_turn():
    assert can_fit(2 * PER, PER) and not can_fit(PER, PER)
    with pytest.raises(ValueError, match="MA-turn needs two intervals of 10 IMU samples at least, got windows of 10"):
        rate_change(np.zeros((1, PER, 9)), PER, N)
    # Two intervals: the newest against the one before it.
    two = windows(np.array([[[0.0, 0.1, 0.2], [0.3, 0.3, 0.3]]]))
    assert np.allclose(rate_change(two, PER, N), [[0.3, 0.2, 0.1]])
