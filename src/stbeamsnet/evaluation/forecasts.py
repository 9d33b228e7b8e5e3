"""Every method's forecasts of a test mission: ST-BeamsNet, the baselines and the noise-floor oracle.

All are forecasters of one signature (evaluation.baselines); an outage of several epochs is forecast
recursively by each (horizon.recursive_forecast). The tables they fill have the columns of `names`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from stbeamsnet.evaluation.baselines import BASELINES, Forecaster
from stbeamsnet.evaluation.horizon import long_outages, oracle, outage_steps, recursive_forecast
from stbeamsnet.evaluation.metrics import speed_metrics
from stbeamsnet.model.training import forecast
from stbeamsnet.names import MODEL, ORACLE, columns, methods_of, true_columns


def network(module) -> Forecaster:
    """Return the trained module as a forecaster."""
    return lambda batch: forecast(module, batch["imu"], batch["dvl_past"])


def forecasters(module, test: dict, step: np.ndarray) -> dict[str, Forecaster]:
    """Return every method as a forecaster of the scored samples: ST-BeamsNet first, the baselines, the oracle last."""
    return {MODEL: network(module), **BASELINES, ORACLE: oracle(test, step)}


def method_forecasts(module, test: dict, step: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Return every method's forecasts (N, 3) of the test samples, ST-BeamsNet first and the oracle last.

    Samples of consecutive epochs form one outage, forecast recursively; `step` (each sample's step in
    its outage) defaults to the runs of consecutive epochs in `test`.
    """
    step = outage_steps(test["mission"], test["epoch"]) if step is None else step
    return {
        name: recursive_forecast(f, test["imu"], test["dvl_past"], step)
        for name, f in forecasters(module, test, step).items()
    }


def predictions_table(test: dict, forecasts: dict[str, np.ndarray]) -> pd.DataFrame:
    """Return the predictions table: mission, t_s, the true vector, then each method's vector."""
    table = {"mission": test["mission"], "t_s": test["t_s"]}
    table.update({c: test["target"][:, i].astype(np.float64) for i, c in enumerate(true_columns())})
    for name, v in forecasts.items():
        table.update({c: v[:, i] for i, c in enumerate(columns(name))})
    return pd.DataFrame(table)


def horizon_table(module, mission_samples: dict, max_s: int) -> pd.DataFrame:
    """Return every method's forecasts of one mission's long outages: one row per outage and step (1..max_s),
    with the interval, the GT attitude and the true vector of each step."""
    outages = long_outages(mission_samples, max_s)
    forecasts = predictions_table(outages, method_forecasts(module, outages, outages["step"]))
    roll, pitch, yaw = outages["attitude"].T
    front = pd.DataFrame(
        {
            "mission": outages["mission"],
            "outage": outages["outage"],
            "step": outages["step"] + 1,
            "t_s": outages["t_s"],
            "dt_s": outages["dt_s"],
            "gt_roll": roll,
            "gt_pitch": pitch,
            "gt_yaw": yaw,
        }
    )
    return pd.concat([front, forecasts.drop(columns=["mission", "t_s"])], axis=1)


def table_metrics(table: pd.DataFrame) -> dict[str, dict]:
    """Return {method: speed metrics} of a predictions table."""
    v_true = table[true_columns()].to_numpy()
    return {m: speed_metrics(v_true, table[columns(m)].to_numpy()) for m in methods_of(table)}
