"""Every method's forecasts of a test mission: ST-BeamsNet, the baselines and the noise-floor oracle.

All are forecasters of one signature (evaluation.baselines); an outage of several epochs is forecast
recursively by each (horizon.recursive_forecast). The tables they fill have the columns of `names`.

The test mission is forecast under several independent DVL noise realisations (inference only): draw
0 is the dataset's own, the paper's protocol; draw d >= 1 passes the clean past vectors through the
unit under test again, with a generator of (seed, mission, d) that no training ever sees.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from stbeamsnet.data.beams import NoiseConfig, redraw_past
from stbeamsnet.data.dataset import draw_rng
from stbeamsnet.evaluation.baselines import BASELINES, Forecaster
from stbeamsnet.evaluation.horizon import long_outages, oracle
from stbeamsnet.evaluation.kalman import KalmanFilter, measurement_variance
from stbeamsnet.evaluation.metrics import speed_metrics
from stbeamsnet.evaluation.turn import TurnModel
from stbeamsnet.names import KF, MA, MA_TURN, MODEL, ORACLE, columns, methods_of, std_columns, true_columns
from stbeamsnet.recursion import outage_steps, recursion


def network(module) -> Forecaster:
    """Return the trained module as a forecaster."""
    # Imported here: the evaluate stage uses this module's scoring only, and Lightning's import is 4 s of it.
    from stbeamsnet.model.training import forecast

    return lambda batch: forecast(module, batch["imu"], batch["dvl_past"])


def forecasters(
    module,
    test: dict,
    step: np.ndarray,
    name: str = MODEL,
    kf: KalmanFilter | None = None,
    turn: TurnModel | None = None,
) -> dict[str, Forecaster]:
    """Return every method as a forecaster of the scored samples: the network (as `name`) first, the baselines,
    the Kalman filter and MA-turn when given, the oracle last."""
    fitted = {**({KF: kf} if kf is not None else {}), **({MA_TURN: turn} if turn is not None else {})}
    return {name: network(module), **BASELINES, **fitted, ORACLE: oracle(test, step)}


def method_runs(
    module,
    test: dict,
    step: np.ndarray | None = None,
    name: str = MODEL,
    kf: KalmanFilter | None = None,
    noise: NoiseConfig | None = None,
    turn: TurnModel | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Return every method's forecasts (N, 3) of the test samples, the network first and the oracle last, and the
    standard deviation (N, 3) of those that give one, before calibration (evaluation/coverage.py):
    - the network: 1, so that calibration makes it the validation missions' RMS error per step and axis;
    - MA and MA-turn: the noise model's and the past vectors' spread, sqrt((R + var(past)) / n);
    - the Kalman filter: its own variance.

    Samples of consecutive epochs form one outage, forecast recursively; `step` (each sample's step in
    its outage) defaults to the runs of consecutive epochs in `test`.
    """
    step = outage_steps(test["mission"], test["epoch"]) if step is None else step
    r = measurement_variance(noise or NoiseConfig())
    forecasts, stds = {}, {}
    for method, f in forecasters(module, test, step, name, kf, turn).items():
        forecasts[method], history = recursion(f, test["imu"], test["dvl_past"], step)
        if method == name:
            stds[method] = np.ones_like(forecasts[method])
        elif method in (MA, MA_TURN):
            stds[method] = np.sqrt((r + history.var(axis=1)) / history.shape[1])
        elif method == KF:
            stds[method] = np.sqrt(f.variance({"dvl_past": history, "step": step}))
    return forecasts, stds


def noise_draws(test: dict, noise: NoiseConfig, draws: int, seed: int) -> list[dict]:
    """Return the test samples under `draws` noise realisations: draw 0 as they are, draw d >= 1 with every
    past vector measured afresh from its clean value."""
    out = [test]
    for d in range(1, draws):
        past = np.array(test["dvl_past"])
        for mission in np.unique(test["mission"]):
            rows = test["mission"] == mission
            past[rows] = redraw_past(test["dvl_past_clean"][rows], noise, draw_rng(seed, str(mission), d))
        out.append({**test, "dvl_past": past})
    return out


def stacked(drawn: list[dict], step: np.ndarray) -> tuple[dict, np.ndarray]:
    """Return the draws' samples one after the other, and each row's outage step.

    Forecast as one set of samples, every step of every draw is one batch: an outage's rows stay consecutive,
    and a recursion reads only its own outage's rows. The network then runs once per step instead of once per
    step and draw, on a few rows each time (the horizon's forecasts took 1.8 s of a run that way).
    """
    return {k: np.concatenate([d[k] for d in drawn]) for k in drawn[0]}, np.tile(step, len(drawn))


def draw_predictions(
    module,
    test: dict,
    noise: NoiseConfig,
    draws: int,
    seed: int,
    name: str = MODEL,
    kf: KalmanFilter | None = None,
    turn: TurnModel | None = None,
) -> pd.DataFrame:
    """Return the predictions table of every method under each noise draw, one after the other, with a draw column."""
    drawn = noise_draws(test, noise, draws, seed)
    every, step = stacked(drawn, outage_steps(test["mission"], test["epoch"]))
    draw = np.repeat(np.arange(len(drawn)), len(test["t_s"]))
    return predictions_table(every, *method_runs(module, every, step, name, kf, noise, turn), draw=draw)


def predictions_table(
    test: dict, forecasts: dict[str, np.ndarray], stds: dict[str, np.ndarray] | None = None, draw=None
) -> pd.DataFrame:
    """Return the predictions table: mission, t_s (and each row's noise draw), the true vector, then each method's
    vector and, where `stds` has one, its standard deviation."""
    table = {"mission": test["mission"], "t_s": test["t_s"]}
    if draw is not None:
        table["draw"] = draw
    table.update({c: test["target"][:, i].astype(np.float64) for i, c in enumerate(true_columns())})
    for name, v in forecasts.items():
        table.update({c: v[:, i] for i, c in enumerate(columns(name))})
        if stds and name in stds:
            table.update({c: stds[name][:, i] for i, c in enumerate(std_columns(name))})
    return pd.DataFrame(table)


def horizon_table(
    module,
    mission_samples: dict,
    max_s: int,
    noise: NoiseConfig | None = None,
    draws: int = 1,
    seed: int = 0,
    name: str = MODEL,
    kf: KalmanFilter | None = None,
    turn: TurnModel | None = None,
) -> pd.DataFrame:
    """Return every method's forecasts of one mission's long outages: one row per noise draw, outage and step
    (1..max_s), with the interval, the GT attitude and the true vector of each step.

    Between draws only the n vectors measured before each outage differ: the recursion never reads the rest.
    """
    outages = long_outages(mission_samples, max_s)
    drawn = noise_draws(outages, noise, draws, seed) if draws > 1 else [outages]
    every, step = stacked(drawn, outages["step"])
    forecasts = predictions_table(every, *method_runs(module, every, step, name, kf, noise, turn))
    roll, pitch, yaw = every["attitude"].T
    front = pd.DataFrame(
        {
            "mission": every["mission"],
            "outage": every["outage"],
            "draw": np.repeat(np.arange(len(drawn)), len(outages["step"])),
            "step": step + 1,
            "t_s": every["t_s"],
            "dt_s": every["dt_s"],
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
