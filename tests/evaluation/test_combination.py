"""ST-BeamsNet + MA: the combination weight per step and axis fitted on a table, applied to another."""

import numpy as np
import pandas as pd
import pytest

from stbeamsnet.evaluation.combination import combination_weights, combine
from stbeamsnet.names import COMBINED, MA, MODEL, columns, std_columns, true_columns


def outages(rng, n: int, sd_net: float, sd_ma: float, rho: float) -> pd.DataFrame:
    """Return a long-outage table of two steps: at step 1 the network's errors have sd_net, MA's sd_ma; at step 2
    the two swap; the errors correlate by rho."""
    step = np.tile([1, 2], n)
    sd = np.where(step[:, None] == 1, [sd_net, sd_ma], [sd_ma, sd_net])  # (2n, 2)
    z = rng.normal(size=(2 * n, 2, 3))
    e_net = sd[:, :1] * z[:, 0]
    e_ma = sd[:, 1:] * (rho * z[:, 0] + np.sqrt(1 - rho**2) * z[:, 1])
    truth = rng.normal(1.5, 0.3, (2 * n, 3))
    t = pd.DataFrame(truth, columns=true_columns())
    t[columns(MODEL)] = truth + e_net
    t[std_columns(MODEL)] = 1.0
    t[columns(MA)] = truth + e_ma
    t["step"] = step
    return t


def test_the_weight_is_the_error_minimising_one_and_the_combination_beats_both_on_new_rows():
    rng = np.random.default_rng(0)
    sd_net, sd_ma, rho = 0.05, 0.10, 0.3
    w = np.asarray(combination_weights(outages(rng, 100_000, sd_net, sd_ma, rho)))
    c = rho * sd_net * sd_ma
    best = (sd_ma**2 - c) / (sd_net**2 + sd_ma**2 - 2 * c)  # Bates and Granger's weight of the better forecast
    assert w.shape == (2, 3)
    assert w[0] == pytest.approx([best] * 3, abs=0.01)
    assert w[1] == pytest.approx([1 - best] * 3, abs=0.01)  # the network is the worse one at step 2
    test = combine(outages(rng, 20_000, sd_net, sd_ma, rho), w.tolist())
    assert list(test.columns[:9]) == true_columns() + columns(MODEL) + std_columns(MODEL)
    assert list(test.columns[9:15]) == columns(COMBINED) + std_columns(COMBINED)
    err = {m: test[columns(m)].to_numpy() - test[true_columns()].to_numpy() for m in (MODEL, MA, COMBINED)}
    for s in (1, 2):
        rows = test["step"].to_numpy() == s
        mse = {m: float(np.mean(e[rows] ** 2)) for m, e in err.items()}
        assert mse[COMBINED] < min(mse[MODEL], mse[MA])


def test_a_forecast_better_everywhere_takes_all_the_weight_and_rows_beyond_the_steps_take_the_last():
    rng = np.random.default_rng(1)
    t = outages(rng, 20_000, 0.05, 0.05, 0.0)
    t[columns(MA)] = t[true_columns()].to_numpy() + 5 * (t[columns(MODEL)].to_numpy() - t[true_columns()].to_numpy())
    w = combination_weights(t)  # MA's error is the network's times 5: any weight on it adds error
    assert np.asarray(w) == pytest.approx(np.ones((2, 3)))
    later = t.assign(step=7)
    assert np.allclose(combine(later, w)[columns(COMBINED)].to_numpy(), later[columns(MODEL)].to_numpy())
