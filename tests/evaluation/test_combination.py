"""ST-BeamsNet + MA: the combination weight per step fitted on validation errors, applied to another table."""

import numpy as np
import pandas as pd
import pytest

from stbeamsnet.evaluation.combination import SHARE, combination_weights, combine, fitted_weights, weight
from stbeamsnet.names import COMBINED, MA, MA_TURN, MODEL, TURNED, columns, std_columns, true_columns

STEPS = 12  # the network errs less than MA up to step 6, more after it


def pair(rng, n: int, sd_net: float, sd_ma: float, rho: float) -> tuple[np.ndarray, np.ndarray]:
    """Return errors (n, 3) of the network and MA with those spreads, correlated by rho."""
    z = rng.normal(size=(2, n, 3))
    return sd_net * z[0], sd_ma * (rho * z[0] + np.sqrt(1 - rho**2) * z[1])


def outages(rng, n: int, good: tuple, bad: tuple) -> pd.DataFrame:
    """Return a long-outage table of n outages of STEPS steps: errors of spreads `good` (network, MA) up to step
    6, `bad` after it."""
    step = np.tile(np.arange(1, STEPS + 1), n)
    e = [pair(rng, len(step), *sd, 0.3) for sd in (good, bad)]
    e_net, e_ma = (np.where(step[:, None] <= 6, e[0][i], e[1][i]) for i in range(2))
    truth = rng.normal(1.5, 0.3, (len(step), 3))
    t = pd.DataFrame(truth, columns=true_columns())
    t[columns(MODEL)] = truth + e_net
    t[std_columns(MODEL)] = 1.0
    t[columns(MA)] = truth + e_ma
    t["step"] = step
    return t


def bates_granger(sd_net: float, sd_ma: float, rho: float) -> float:
    c = rho * sd_net * sd_ma
    return (sd_ma**2 - c) / (sd_net**2 + sd_ma**2 - 2 * c)


def shrunk(w: float) -> float:
    return 0.5 + SHARE * (w - 0.5)


def test_each_weight_is_the_error_minimising_one_shrunk_to_a_half_and_the_combination_beats_both_on_new_rows():
    rng = np.random.default_rng(0)
    good, bad = (0.05, 0.10), (0.10, 0.05)
    long = outages(rng, 20_000, good, bad)
    w = np.asarray(combination_weights(long, pair(rng, 200_000, 0.04, 0.08, 0.5)))
    fitted = fitted_weights(long)
    assert w.shape == (STEPS, 3) and (w == w[:, :1]).all()  # one weight for the three axes
    assert w[0, 0] == pytest.approx(bates_granger(0.04, 0.08, 0.5), abs=0.01)  # step 1: the one-epoch errors, whole
    for s in (2, 3, 4):  # windows of steps 1 .. 6 alone
        assert fitted[s - 1] == pytest.approx(bates_granger(*good, 0.3), abs=0.01)
        assert w[s - 1, 0] == pytest.approx(shrunk(fitted[s - 1]))
    for s in (9, 10):  # windows of steps 7 .. 12 alone
        assert fitted[s - 1] == pytest.approx(bates_granger(*bad, 0.3), abs=0.01)
        assert w[s - 1, 0] == pytest.approx(shrunk(fitted[s - 1]))
    assert 0.5 < w[2, 0] < fitted[2] and fitted[9] < w[9, 0] < 0.5  # towards the plain mean, not past it
    test = combine(outages(rng, 5_000, good, bad), [[f] * 3 for f in fitted])  # the fitted weights, unshrunk
    assert list(test.columns[:9]) == true_columns() + columns(MODEL) + std_columns(MODEL)
    assert list(test.columns[9:15]) == columns(COMBINED) + std_columns(COMBINED)
    err = {m: test[columns(m)].to_numpy() - test[true_columns()].to_numpy() for m in (MODEL, MA, COMBINED)}
    for s in (3, 10):
        rows = test["step"].to_numpy() == s
        mse = {m: float(np.mean(e[rows] ** 2)) for m, e in err.items()}
        assert mse[COMBINED] < min(mse[MODEL], mse[MA])


def test_a_forecast_better_everywhere_takes_all_the_weight_and_rows_beyond_the_steps_take_the_last():
    rng = np.random.default_rng(1)
    e = rng.normal(0, 0.05, (1000, 3))
    assert weight(e, 5 * e) == 1.0  # MA's error is the network's times 5: any weight on it adds error
    assert weight(5 * e, e) == 0.0
    assert weight(e, e) == 0.5  # two forecasts that agree everywhere: either
    t = outages(rng, 100, (0.05, 0.10), (0.10, 0.05))
    later = t.assign(step=STEPS + 7)
    w = [[1.0] * 3] * (STEPS - 1) + [[0.0] * 3]
    assert np.allclose(combine(later, w)[columns(COMBINED)].to_numpy(), later[columns(MA)].to_numpy())


def test_the_turn_combination_weighs_ma_turn_and_stands_after_the_ma_one():
    rng = np.random.default_rng(2)
    t = outages(rng, 2_000, (0.05, 0.10), (0.10, 0.05))
    t[columns(MA_TURN)] = t[columns(MODEL)].to_numpy() + 10.0  # a partner far from both: weight 1 on the network
    e_net = t[columns(MODEL)].to_numpy() - t[true_columns()].to_numpy()
    w_ma = combination_weights(t, (e_net, t[columns(MA)].to_numpy() - t[true_columns()].to_numpy()))
    w_turn = combination_weights(t, (e_net, e_net + 10.0), TURNED)
    assert np.allclose(w_turn[0], 1.0, atol=1e-3) and np.allclose(w_turn[1:], shrunk(1.0), atol=1e-3)
    assert not np.allclose(w_ma, w_turn, atol=0.05)  # each from its own partner
    both = combine(combine(t, w_ma), w_turn, TURNED)
    at = list(both.columns)
    assert at.index(std_columns(MODEL)[-1]) < at.index(columns(COMBINED)[0]) < at.index(columns(TURNED)[0])
    first = both["step"].to_numpy() == 1
    assert np.allclose(both[columns(TURNED)].to_numpy()[first], t[columns(MODEL)].to_numpy()[first], atol=1e-3)
    assert both[columns(COMBINED)].equals(combine(t, w_ma)[columns(COMBINED)])
