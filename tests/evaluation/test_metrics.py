import json
import math

import numpy as np
import pytest

from stbeamsnet.evaluation.metrics import speed_errors, speed_metrics

# true speeds 5, 1, 2, 2 (mean 2.5); predicted speeds 4, 1, 3, 3
V_TRUE = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 1.0], [0.0, 2.0, 0.0], [0.0, 0.0, 2.0]])
V_PRED = np.array([[0.0, 0.0, 4.0], [1.0, 0.0, 0.0], [0.0, 0.0, 3.0], [0.0, 3.0, 0.0]])


def test_metrics_by_hand():
    m = speed_metrics(V_TRUE, V_PRED)
    # speed errors s - s_hat = 1, 0, -1, -1
    assert m["rmse"] == pytest.approx(math.sqrt(3 / 4))
    assert m["mae"] == pytest.approx(0.75)
    assert m["rmse_pct"] == pytest.approx(100 * math.sqrt(3 / 4) / 2.5)
    assert m["mae_pct"] == pytest.approx(30.0)
    # SS_tot = 2.5^2 + 1.5^2 + 0.5^2 + 0.5^2 = 9; SS_res = 3
    assert m["r2"] == pytest.approx(1 - 3 / 9)
    # var(e) = 3/4 - (1/4)^2 = 0.6875, var(s) = 9/4: VAF ignores the mean error, R^2 does not
    assert m["vaf"] == pytest.approx(100 * (1 - 0.6875 / 2.25))
    # per-axis differences: x 3, -1, 0, 0; y 4, 0, 2, -3; z -4, 1, -3, 2
    assert m["vec_rmse"]["x"] == pytest.approx(math.sqrt(10 / 4))
    assert m["vec_rmse"]["y"] == pytest.approx(math.sqrt(29 / 4))
    assert m["vec_rmse"]["z"] == pytest.approx(math.sqrt(30 / 4))


def test_metrics_are_plain_floats_for_json():
    m = speed_metrics(V_TRUE, V_PRED)
    values = [v for k, v in m.items() if k != "vec_rmse"] + list(m["vec_rmse"].values())
    assert all(type(v) is float for v in values)
    assert json.loads(json.dumps(m)) == m


def test_signed_speed_errors_are_pred_minus_true():
    np.testing.assert_allclose(speed_errors(V_TRUE, V_PRED), [-1.0, 0.0, 1.0, 1.0])


def test_perfect_forecast_and_speed_only_scoring():
    m = speed_metrics(V_TRUE, V_TRUE)
    assert (m["rmse"], m["mae"], m["r2"], m["vaf"]) == (0.0, 0.0, 1.0, 100.0)
    # the same speeds pointing elsewhere: perfect on the speed, not on the components
    m = speed_metrics(V_TRUE, V_TRUE[:, ::-1])
    assert m["rmse"] == pytest.approx(0.0) and m["r2"] == pytest.approx(1.0)
    assert m["vec_rmse"]["x"] > 0


def test_constant_true_speed_gives_nan_ratios():
    v = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    m = speed_metrics(v, v * 1.1)
    assert m["rmse"] == pytest.approx(0.1)
    assert math.isnan(m["r2"]) and math.isnan(m["vaf"])


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match=r"must both be \(N, 3\)"):
        speed_metrics(V_TRUE, V_PRED[:3])
    with pytest.raises(ValueError, match="empty"):
        speed_metrics(np.zeros((0, 3)), np.zeros((0, 3)))
