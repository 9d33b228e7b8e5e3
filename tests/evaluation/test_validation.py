"""The validation missions' scores pooled for metrics.json: what a choice between configurations reads."""

import numpy as np
import pytest

from stbeamsnet.errors import InputError
from stbeamsnet.evaluation.evaluate import validation_summary
from stbeamsnet.io import write_json


def scores(network: str, one: float, ma: float, curve: list[float], ma_curve: list[float]) -> dict:
    return {
        "missions": ["V"],
        "rmse_mps": {network: one, "ma": ma},
        "horizon": {"steps": [1, 2], "outages": 1, "rmse_mps": {network: curve, "ma": ma_curve, "oracle": [0, 0]}},
    }


def test_runs_pool_as_mean_rmse_and_root_mean_square_per_step_ma_once_per_configured_run(tmp_path):
    for fold, k in (("A", 1.0), ("B", 2.0)):
        write_json(
            tmp_path / fold / "seed1.validation.json", scores("st_beamsnet", 0.1 * k, 0.2 * k, [k, 3 * k], [2, 4])
        )
        write_json(
            tmp_path / fold / "paper_seed1.validation.json", scores("st_beamsnet_paper", 0.3, 9.0, [5, 5], [7, 7])
        )
    out = validation_summary(tmp_path, ["A", "B"], [1], [1])
    m = out["methods"]
    assert set(m) == {"st_beamsnet", "ma", "st_beamsnet_paper"} and out["steps"] == [1, 2]
    assert m["st_beamsnet"]["rmse_mps"] == pytest.approx(0.15)
    assert m["ma"]["rmse_mps"] == pytest.approx(0.3)  # the paper runs' MA (9.0) is not counted again
    np.testing.assert_allclose(m["st_beamsnet"]["horizon_rmse_mps"], [np.sqrt(2.5), np.sqrt(22.5)])
    np.testing.assert_allclose(m["ma"]["horizon_rmse_mps"], [2, 4])
    with pytest.raises(InputError, match="C/seed1.validation.json: missing"):
        validation_summary(tmp_path, ["A", "C"], [1], [])
