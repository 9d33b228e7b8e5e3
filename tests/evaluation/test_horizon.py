import json
from dataclasses import asdict

import numpy as np
import pandas as pd
import pytest
import torch

from stbeamsnet.data.beams import NoiseConfig
from stbeamsnet.data.dataset import DatasetConfig, OutageConfig, build_windows, mission_seed
from stbeamsnet.data.samples import load, select
from stbeamsnet.data.split import fit_stats
from stbeamsnet.errors import InputError
from stbeamsnet.evaluation.baselines import BASELINES
from stbeamsnet.evaluation.evaluate import evaluate_horizon
from stbeamsnet.evaluation.forecasts import horizon_table, method_runs
from stbeamsnet.evaluation.horizon import horizon_metrics, long_outages, oracle
from stbeamsnet.model.network import ModelConfig
from stbeamsnet.model.reckoning import residual_stats
from stbeamsnet.model.training import ForecastModule, forecast
from stbeamsnet.names import ORACLE
from stbeamsnet.recursion import outage_steps, recursive_forecast
from tables import mission_table

WHITE = DatasetConfig(noise=NoiseConfig(scale_factor=0, bias_mps=0))  # white noise alone: averages as 1/sqrt(n)


def windows(n_epochs: int, outage: OutageConfig | None = None, dataset: DatasetConfig | None = None):
    return build_windows(
        mission_table(n_epochs, window=10),
        "M",
        dataset or DatasetConfig(),
        outage or OutageConfig(),
        mission_seed(42, "M"),
        window=10,
    )


def tiny_module(samples) -> ForecastModule:
    torch.manual_seed(0)
    stats = {**fit_stats(samples["imu"], samples["target"]), **residual_stats(samples["target"], samples["dvl_past"])}
    return ForecastModule(
        asdict(ModelConfig(gamma=1, D=8, h=2, ffe=16, b=1, k=1, integrals=False, rotation=False, levelled=True)),
        stats,
        imu_len=10,
        dvl_len=3,
    ).eval()


def ma(batch):
    return batch["dvl_past"].mean(axis=1)


def oracle_forecast(samples, step):
    return oracle(samples, step)({"row": np.arange(len(step))})


def test_outage_steps_count_consecutive_epochs_within_a_mission():
    mission = np.array(["A"] * 5 + ["B"] * 3)
    epoch = np.array([4, 5, 6, 10, 11, 12, 13, 20])
    assert outage_steps(mission, epoch).tolist() == [0, 1, 2, 0, 1, 0, 1, 0]


def test_recursion_feeds_back_its_own_forecasts_never_the_removed_measurements():
    past = np.zeros((3, 3, 3))
    past[0] = np.array([1.0, 2.0, 3.0])[:, None]  # the measured vectors before the outage
    past[1:] = 999.0  # measured during the outage: must never be read
    imu = np.zeros((3, 10, 6))
    step = np.array([0, 1, 2])
    np.testing.assert_allclose(recursive_forecast(ma, imu, past, step)[:, 0], [2.0, 7 / 3, 22 / 9])
    last = lambda batch: batch["dvl_past"][:, -1]  # noqa: E731
    np.testing.assert_allclose(recursive_forecast(last, imu, past, step)[:, 0], [3.0, 3.0, 3.0])
    # One missing epoch per outage is the one-shot forecast.
    np.testing.assert_array_equal(recursive_forecast(ma, imu, past, np.zeros(3, int)), past.mean(axis=1))


def test_oracle_error_is_the_mean_noise_of_the_vectors_before_the_outage():
    s = windows(400, dataset=WHITE)
    steps = np.zeros(len(s["target"]), dtype=int)
    error = oracle_forecast(s, steps) - s["target"]
    single = s["dvl_past"][:, -1].astype(np.float64) - s["dvl_past_clean"][:, -1]
    # The mean of n = 3 independent measurement errors: 1/sqrt(3) = 0.58 of one vector's spread.
    assert 0.5 < error[:, 1].std() / single[:, 1].std() < 0.66
    long = long_outages(s, max_s=10)
    error = oracle_forecast(long, long["step"]) - long["target"]
    per_outage = error.reshape(-1, 10, 3)
    np.testing.assert_allclose(per_outage, np.repeat(per_outage[:, :1], 10, axis=1), atol=1e-12)  # any horizon
    clean = windows(40, dataset=DatasetConfig(noise=NoiseConfig(scale_factor=0, bias_mps=0, std_mps=0)))
    np.testing.assert_allclose(oracle_forecast(clean, np.zeros(37, int)), clean["target"], atol=1e-6)


def test_long_outages_are_whole_and_each_follows_n_measured_epochs():
    s = windows(80)  # samples of epochs 4..80
    long = long_outages(s, max_s=30)
    assert long["epoch"].reshape(-1, 30)[:, 0].tolist() == [4, 37] and long["epoch"][-1] == 66
    assert long["step"].tolist() == list(range(30)) * 2 and long["outage"].tolist() == [0] * 30 + [1] * 30
    measured_at = {int(e) - 1: v for e, v in zip(s["epoch"], s["dvl_past"][:, -1])}  # epoch -> its measured vector
    np.testing.assert_array_equal(long["dvl_past"][30], np.stack([measured_at[e] for e in (34, 35, 36)]))
    assert not {34, 35, 36} & set(long["epoch"].tolist())
    assert len(long_outages(windows(20), max_s=30)["target"]) == 0


def test_paper_case_is_the_one_shot_forecast_of_every_method():
    s = windows(60)
    test = select(s, s["is_outage"])
    module = tiny_module(s)
    out = method_runs(module, test)[0]
    assert list(out) == ["st_beamsnet", *BASELINES, ORACLE]
    np.testing.assert_array_equal(out["st_beamsnet"], forecast(module, test["imu"], test["dvl_past"]))
    for name, f in BASELINES.items():
        np.testing.assert_array_equal(out[name], f({"imu": test["imu"], "dvl_past": test["dvl_past"]}))


def test_longer_outages_are_forecast_recursively_by_every_method():
    s = windows(60, outage=OutageConfig(period_s=6, length_s=2))
    test = select(s, s["is_outage"])
    assert test["epoch"][:4].tolist() == [6, 7, 12, 13]
    module = tiny_module(s)
    out = method_runs(module, test)[0]
    second = np.arange(1, len(test["target"]), 2)  # the second epoch of every outage
    # Zero-order hold holds its own forecast, not the vector measured at the outage's first epoch.
    np.testing.assert_array_equal(out["last"][second], out["last"][second - 1])
    assert not np.allclose(out["last"][second], test["dvl_past"][second, -1])
    history = np.concatenate([test["dvl_past"][second - 1, 1:], out["st_beamsnet"][second - 1, None]], axis=1)
    np.testing.assert_allclose(out["st_beamsnet"][second], forecast(module, test["imu"][second], history), atol=1e-6)
    oracle_error = out[ORACLE] - test["target"]
    np.testing.assert_allclose(oracle_error[second], oracle_error[second - 1], atol=1e-6)


def test_horizon_metrics_integrate_the_speed_error_and_rotate_it_with_the_attitude():
    # Two outages of 3 steps (dt 1 s and 2 s), heading east (yaw 90 deg); truth 1 m/s forward.
    rows = []
    for outage, dt in ((0, 1.0), (1, 2.0)):
        for step in (1, 2, 3):
            rows.append(
                {
                    "mission": "M",
                    "outage": outage,
                    "step": step,
                    "t_s": 0.0,
                    "dt_s": dt,
                    "gt_roll": 0.0,
                    "gt_pitch": 0.0,
                    "gt_yaw": np.pi / 2,
                    "vx_true": 1.0,
                    "vy_true": 0.0,
                    "vz_true": 0.0,
                    "fast_vx": 1.1,
                    "fast_vy": 0.0,
                    "fast_vz": 0.0,  # 0.1 m/s too fast
                    "sway_vx": 1.0,
                    "sway_vy": 0.2 * (1 + outage),
                    "sway_vz": 0.0,
                }
            )  # a sideways error
    h = horizon_metrics(pd.DataFrame(rows), nav_frame=True)
    assert h["steps"] == [1, 2, 3] and h["outages"] == 2 and h["elapsed_s"] == [1.5, 3.0, 4.5]
    fast, sway = h["methods"]["fast"], h["methods"]["sway"]
    np.testing.assert_allclose(fast["rmse"], [0.1] * 3)
    steps = np.array([1, 2, 3])
    np.testing.assert_allclose(fast["distance_rms_m"], 0.1 * steps * np.sqrt((1 + 4) / 2))
    np.testing.assert_allclose(fast["position_rms_m"], fast["distance_rms_m"])  # along track, now east
    e_speed = np.array([np.hypot(1, 0.2) - 1, np.hypot(1, 0.4) - 1])
    np.testing.assert_allclose(sway["distance_rms_m"], steps * np.sqrt(((e_speed * [1, 2]) ** 2).mean()))
    # A sideways error heading east is a north/south error: 0.2 and 0.4 m/s across, 1 and 2 s per step.
    np.testing.assert_allclose(sway["position_rms_m"], steps * np.sqrt((0.2**2 + 0.8**2) / 2))
    assert "position_rms_m" not in horizon_metrics(pd.DataFrame(rows), nav_frame=False)["methods"]["fast"]


def test_horizon_table_and_evaluate_score_every_method_at_every_step(tmp_path):
    s = windows(80)
    table = horizon_table(tiny_module(s), s, max_s=5)
    head = ["mission", "outage", "draw", "step", "t_s", "dt_s", "gt_roll", "gt_pitch", "gt_yaw", "vx_true"]
    assert list(table.columns[:10]) == head
    assert table["step"].tolist()[:6] == [1, 2, 3, 4, 5, 1] and len(table) == 5 * 10
    for fold, rows in (("F1", table), ("F2", table.iloc[:25])):
        (tmp_path / "h" / fold).mkdir(parents=True)
        rows.to_csv(tmp_path / "h" / fold / "seed0.csv", index=False)
    out = evaluate_horizon(tmp_path / "h", ["F1", "F2"], [0], [], tmp_path / "horizon.json", nav_frame=False)
    assert json.loads((tmp_path / "horizon.json").read_text()) == out
    assert out["steps"] == [1, 2, 3, 4, 5] and out["outages"] == 15
    assert out["folds"]["F2"]["outages"] == 5
    assert set(out["methods"]) == {"st_beamsnet", "st_beamsnet_ens", *BASELINES, ORACLE}
    assert out["methods"]["st_beamsnet_ens"] == out["methods"]["st_beamsnet"]  # one seed: its own ensemble
    pooled = pd.concat([table, table.iloc[:25]])
    first = pooled[pooled["step"] == 1]
    e = np.linalg.norm(first[["ma_vx", "ma_vy", "ma_vz"]].to_numpy(), axis=1) - np.linalg.norm(
        first[["vx_true", "vy_true", "vz_true"]].to_numpy(), axis=1
    )
    assert out["methods"]["ma"]["rmse"][0] == pytest.approx(np.sqrt(np.mean(e**2)))
    assert out["methods"]["ma"]["distance_rms_m"][0] == pytest.approx(np.sqrt(np.mean((e * first["dt_s"]) ** 2)))


def test_samples_keep_the_clean_past_and_the_attitude_and_old_files_are_named(tmp_path):
    table = mission_table(30, window=10)
    table["gt_yaw"] = np.linspace(0, 1, 30)
    s = build_windows(table, "M", DatasetConfig(), OutageConfig(), mission_seed(42, "M"), window=10)
    v = table[["dvl_x", "dvl_y", "dvl_z"]].to_numpy()
    np.testing.assert_allclose(s["dvl_past_clean"][5], v[[5, 6, 7]], rtol=1e-6)  # sample 5 is row 8
    assert np.abs(s["dvl_past"][5] - s["dvl_past_clean"][5]).max() > 1e-3  # the noisy ones differ
    np.testing.assert_allclose(s["attitude"][:, 2], table["gt_yaw"].to_numpy()[3:])
    old = {k: v for k, v in s.items() if k != "dvl_past_clean"}
    np.savez(tmp_path / "old.npz", **old)
    with pytest.raises(InputError, match="old.npz: no dvl_past_clean array, written by an older dataset stage"):
        load(tmp_path / "old.npz")
