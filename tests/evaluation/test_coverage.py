"""Uncertainty scores: coverage on Gaussian and Student-t errors, the variance scale calibration and its degrees of
freedom, a bad sigma's error."""

import numpy as np
import pandas as pd
import pytest

from stbeamsnet.errors import InputError
from stbeamsnet.evaluation.coverage import (
    calibrate,
    coverage,
    effective_count,
    scores,
    uncertainty_metrics,
    variance_dof,
    variance_scales,
)
from stbeamsnet.names import columns, dof_columns, std_columns, true_columns


def table(e: np.ndarray, sigma: np.ndarray, step=None) -> pd.DataFrame:
    """Return a forecast table of method m with errors e (N, 3) and sigmas (N, 3)."""
    t = pd.DataFrame(np.zeros((len(e), 3)), columns=true_columns())
    t[columns("m")] = e
    t[std_columns("m")] = sigma
    if step is not None:
        t["step"] = step
    return t


def test_coverage_of_gaussian_errors_is_nominal_and_of_too_narrow_ones_is_not():
    rng = np.random.default_rng(0)
    sigma = np.exp(rng.normal(0, 0.5, (200_000, 3)))  # heteroscedastic: a different sigma on every row
    e = rng.normal(0, sigma)
    s = scores(e, sigma)
    assert s["coverage_68"]["axes"] == pytest.approx([0.6827] * 3, abs=0.004)
    assert s["coverage_95"]["axes"] == pytest.approx([0.9545] * 3, abs=0.002)
    assert s["sharpness_mps"]["pooled"] == pytest.approx(float(sigma.mean()))
    narrow = scores(e, sigma / 2)
    assert narrow["coverage_68"]["pooled"] == pytest.approx(0.3829, abs=0.004)  # P(|z| < 0.5)
    assert narrow["nll"]["pooled"] > s["nll"]["pooled"] and narrow["crps_mps"]["pooled"] > s["crps_mps"]["pooled"]
    # The log score of N(0, 1) at 0 is log(sqrt(2 pi)).
    assert scores(np.zeros((1, 3)), np.ones((1, 3)))["nll"]["pooled"] == pytest.approx(0.5 * np.log(2 * np.pi))
    assert coverage(np.array([[0.9], [1.1]]), np.ones((2, 1)), 0.6827).tolist() == [0.5]


def test_the_variance_scale_per_step_makes_the_validation_errors_calibrated():
    rng = np.random.default_rng(1)
    step = np.tile([1, 2], 50_000)
    truth_sigma = np.where(step[:, None] == 1, 0.1, 0.3) * np.ones((1, 3))
    validation = table(rng.normal(0, truth_sigma), np.full((len(step), 3), 0.05), step)
    scales = variance_scales(validation)
    assert np.sqrt(scales["m"]) == pytest.approx(np.array([[2.0] * 3, [6.0] * 3]), rel=0.01)
    test = table(rng.normal(0, truth_sigma), np.full((len(step), 3), 0.05), step)
    by_step = uncertainty_metrics({"m": [calibrate(test, scales)]}, steps=[1, 2])
    for s in ("1", "2"):
        assert by_step["m"][s]["coverage_95"]["pooled"] == pytest.approx(0.9545, abs=0.005)
    one_epoch = calibrate(table(np.zeros((2, 3)), np.full((2, 3), 0.05)), scales)  # no step: step 1's scale
    assert one_epoch[std_columns("m")].to_numpy() == pytest.approx(np.full((2, 3), 0.1), rel=0.01)


def test_a_nan_standard_deviation_is_refused_with_its_row():
    sigma = np.ones((3, 3))
    sigma[2, 1] = np.nan
    with pytest.raises(InputError, match=r"m: the standard deviation of row 2 is \[1.0, nan, 1.0\]"):
        uncertainty_metrics({"m": [table(np.zeros((3, 3)), sigma)]})


def test_student_t_errors_are_covered_by_their_t_intervals_and_not_by_the_gaussians():
    rng = np.random.default_rng(2)
    nu, sigma = 4.0, np.full((200_000, 3), 0.2)
    e = sigma * rng.standard_t(nu, sigma.shape)
    t = scores(e, sigma, np.full_like(sigma, nu))
    assert t["coverage_68"]["pooled"] == pytest.approx(0.6827, abs=0.004)
    assert t["coverage_95"]["pooled"] == pytest.approx(0.9545, abs=0.002)
    gaussian = scores(e, sigma)
    assert gaussian["coverage_95"]["pooled"] < 0.94  # the t's tails: P(|t_4| < 2) = 0.884
    assert t["nll"]["pooled"] < gaussian["nll"]["pooled"] and t["crps_mps"]["pooled"] < gaussian["crps_mps"]["pooled"]


def test_the_effective_count_is_the_outages_when_their_draws_agree_and_the_rows_when_they_do_not():
    rng = np.random.default_rng(3)
    outages, draws = 40, 5
    cluster = np.repeat(np.arange(outages), draws)
    shared = np.repeat(rng.normal(0, 1, (outages, 3)) ** 2, draws, axis=0)  # every draw of an outage the same
    assert effective_count(shared, cluster) == pytest.approx([outages] * 3, rel=0.05)
    independent = rng.normal(0, 1, (outages * draws, 3)) ** 2
    assert effective_count(independent, cluster) == pytest.approx([outages * draws] * 3, rel=0.35)


def test_calibration_writes_each_steps_degrees_of_freedom_beside_its_scale():
    rng = np.random.default_rng(4)
    outages, draws = 30, 4
    step = np.tile(np.repeat([1, 2], draws), outages)
    outage = np.repeat(np.arange(outages), 2 * draws)
    sigma = np.full((len(step), 3), 0.05)
    late = np.repeat(rng.normal(0, 0.3, (outages, 3)), draws, axis=0)  # step 2: the outage's own, every draw
    e = np.empty((len(step), 3))
    e[step == 1] = rng.normal(0, 0.1, ((step == 1).sum(), 3))
    e[step == 2] = late
    validation = table(e, sigma, step).assign(outage=outage)
    dofs = variance_dof(validation)
    assert np.asarray(dofs["m"])[0] == pytest.approx([outages * draws] * 3, rel=0.35)
    assert np.asarray(dofs["m"])[1] == pytest.approx([outages] * 3, rel=0.05)
    test = calibrate(table(np.zeros((3, 3)), np.ones((3, 3)), [1, 2, 5]), variance_scales(validation), dofs)
    assert test[dof_columns("m")].to_numpy() == pytest.approx(np.asarray(dofs["m"])[[0, 1, 1]])
    assert dof_columns("m")[0] not in calibrate(test.drop(columns=dof_columns("m")), variance_scales(validation))
