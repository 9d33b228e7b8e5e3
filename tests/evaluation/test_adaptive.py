"""A mission's own uncertainty scale: rho from its one-step residuals before each outage, and what it mends."""

import numpy as np
import pandas as pd
import pytest

from stbeamsnet.errors import ConfigError
from stbeamsnet.evaluation.adaptive import adapt, check_prior, mission_ratio, outage_start, residual_variance
from stbeamsnet.evaluation.coverage import calibrate, coverage, errors, variance_dof, variance_scales
from stbeamsnet.names import columns, std_columns, true_columns


def residual_table(mission: str, r: np.ndarray, t0: float = 0.0) -> pd.DataFrame:
    """Return one mission's residuals of method m (N, 3), one epoch a second from t0."""
    table = pd.DataFrame({"mission": mission, "t_s": t0 + np.arange(len(r), dtype=float)})
    table[columns("m")] = r
    return table


def long_table(mission: str, e: np.ndarray, starts: np.ndarray, steps: int) -> pd.DataFrame:
    """Return a long-outage table of method m: outages starting at `starts` [s], `steps` steps each, errors e (K*L, 3),
    sigma 1."""
    k = len(starts)
    table = pd.DataFrame(
        {
            "mission": mission,
            "outage": np.repeat(np.arange(k), steps),
            "draw": 0,
            "step": np.tile(np.arange(1, steps + 1), k),
            "t_s": (starts[:, None] + np.arange(steps)[None]).ravel().astype(float),
        }
    )
    table[true_columns()] = 0.0
    table[columns("m")] = e
    table[std_columns("m")] = 1.0
    return table


def test_rho_is_the_prior_weighted_mean_of_the_residuals_before_the_outage():
    r = np.arange(1.0, 31.0).reshape(10, 3) / 10  # epochs t = 0..9
    residuals = residual_table("a", r)
    c = [0.5, 2.0, 4.0]
    table = pd.DataFrame({"mission": ["a", "a", "a", "b"], "t_s": [0.0, 4.0, 20.0, 4.0]})  # one-epoch rows
    rho = mission_ratio(table, residuals, c, "m", 5.0)
    np.testing.assert_allclose(rho[0], 1.0)  # no epoch measured before it: the prior alone
    expected = (5.0 + (r[:4] ** 2 / c).sum(axis=0)) / (5.0 + 4)  # t = 0..3, not its own epoch
    np.testing.assert_allclose(rho[1], expected, rtol=1e-12)
    np.testing.assert_allclose(rho[2], (5.0 + (r**2 / c).sum(axis=0)) / 15.0, rtol=1e-12)
    np.testing.assert_allclose(rho[3], 1.0)  # a mission without residuals
    assert residual_variance(residuals)["m"] == pytest.approx((r**2).mean(axis=0).tolist())


def test_an_outage_reads_no_residual_from_its_own_epochs_or_later():
    rng = np.random.default_rng(1)
    residuals = residual_table("a", rng.normal(0, 1, (100, 3)))
    table = long_table("a", rng.normal(0, 1, (2 * 10, 3)), np.array([20.0, 60.0]), 10)
    np.testing.assert_array_equal(outage_start(table), np.repeat([20.0, 60.0], 10))
    before = adapt(table, residuals, {"m": [1.0, 1.0, 1.0]}, 30.0)
    later = residuals.copy()
    later.loc[later["t_s"] >= 20.0, columns("m")] *= 100.0  # what the vehicle has not measured at the first outage
    after = adapt(table, later, {"m": [1.0, 1.0, 1.0]}, 30.0)
    first = table["outage"] == 0
    np.testing.assert_array_equal(after.loc[first, std_columns("m")], before.loc[first, std_columns("m")])
    assert (after.loc[~first, std_columns("m")].to_numpy() > 5 * before.loc[~first, std_columns("m")].to_numpy()).all()
    # Every step of an outage takes its first epoch's rho; the forecasts are left as they were.
    sigma = before[std_columns("m")].to_numpy()
    assert np.ptp(sigma[:10], axis=0).max() == 0 and np.ptp(sigma[10:], axis=0).max() == 0
    pd.testing.assert_frame_equal(before[columns("m")], table[columns("m")])


def test_off_leaves_the_table_and_a_bad_prior_is_refused():
    table = long_table("a", np.ones((5, 3)), np.array([3.0]), 5)
    assert adapt(table, residual_table("a", 3 * np.ones((9, 3))), {"m": [1.0] * 3}, None) is table
    check_prior(None)
    check_prior(30.0)
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ConfigError, match="evaluate.prior_epochs"):
            check_prior(bad)


def test_a_noisier_mission_than_the_validation_one_is_covered_once_adapted():
    """Calibrated on a mission whose errors have sigma 1, a mission whose forecasts err 3 times as much (the
    one-step residuals too) is covered far too little; its own rho restores the nominal coverage."""
    rng = np.random.default_rng(2)
    steps, starts = 5, np.arange(40.0, 4000.0, 40.0)

    def mission(name: str, scale: float) -> tuple[pd.DataFrame, pd.DataFrame]:
        e = rng.normal(0, scale, (len(starts) * steps, 3))
        return long_table(name, e, starts, steps), residual_table(name, rng.normal(0, scale, (4000, 3)))

    (val, val_r), (test, test_r) = mission("v", 1.0), mission("t", 3.0)
    c = residual_variance(val_r)
    nu0 = 30.0

    def covered(fitted: pd.DataFrame, scored: pd.DataFrame) -> float:
        calibrated = calibrate(scored, variance_scales(fitted), variance_dof(fitted))
        e, sigma = errors(calibrated, "m")
        return float(coverage(e, sigma, 0.9545).mean())

    assert covered(val, test) < 0.60  # 2 sigma of the wrong level is 2/3 of one: P(|z| < 2/3) = 0.50
    assert covered(adapt(val, val_r, c, nu0), adapt(test, test_r, c, nu0)) == pytest.approx(0.9545, abs=0.015)
