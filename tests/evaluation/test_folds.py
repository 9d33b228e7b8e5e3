"""A train entry (fold x seed): what it reads of the test mission, and what its outputs hold."""

import json

import numpy as np
import pandas as pd
import pytest
import torch

from stbeamsnet.data.beams import NoiseConfig, unit_under_test
from stbeamsnet.data.dataset import DatasetConfig, OutageConfig, build_windows, draw_rng, mission_seed
from stbeamsnet.data.samples import concat
from stbeamsnet.data.split import fit_stats, fold_samples, make_folds, newest_imu
from stbeamsnet.evaluation.adaptive import MEASURED
from stbeamsnet.evaluation.folds import FoldOutputs, FoldRun, run_fold
from stbeamsnet.evaluation.metrics import speed_metrics
from stbeamsnet.evaluation.turn import TurnModel, fit_turn
from stbeamsnet.model.network import ModelConfig
from stbeamsnet.model.settings import TrainConfig
from stbeamsnet.names import columns, dof_columns, std_columns, true_columns
from tables import mission_table

MISSIONS = ["M1", "M2", "M3"]
WINDOW = 10


def make_samples() -> dict:
    parts = [
        build_windows(
            mission_table(48, window=WINDOW, seed=i, offset=0.1 * i),
            m,
            DatasetConfig(),
            OutageConfig(),
            mission_seed(42, m),
            window=WINDOW,
        )
        for i, m in enumerate(MISSIONS)
    ]
    return concat(parts)


def train_entries(
    samples: dict, folder, seeds=(1, 2), draws: int = 3, validation: bool = False, prior_epochs: float | None = None
) -> dict[int, FoldOutputs]:
    """Train fold M1 once per seed (fresh noise every epoch) and score it under `draws` noise draws; with
    `validation`, also write the validation missions' scores; `prior_epochs`: the mission scale's nu0."""
    fold = make_folds(MISSIONS, ["M1"], 1)[0]
    train, _, _ = fold_samples(samples, fold, "all")
    stats = fit_stats(train["imu"], train["target"])
    cfg = TrainConfig(target="residual", batch_size=16, max_epochs=2, patience=5, threads=1, fresh_noise=True)
    out = {}
    for seed in seeds:
        run = FoldRun(
            fold=fold,
            seed=seed,
            method="st_beamsnet",
            model=ModelConfig(gamma=1, D=8, h=2, ffe=16, b=1, k=1, integrals=False, rotation=False, levelled=False),
            train=cfg,
            noise=NoiseConfig(),
            draws=draws,
            draw_seed=42,
            imu_len=2 * WINDOW,
            window=WINDOW,
            prior_epochs=prior_epochs,
        )
        outputs = FoldOutputs.under(folder, _Paths, "M1", seed)
        outputs = FoldOutputs(
            outputs.model_dir,
            outputs.forecasts,
            outputs.metrics,
            None,
            outputs.validation if validation else None,
            outputs.validation_horizon if validation else None,
        )
        run_fold(samples, run, stats, outputs, track=None, progress=False)
        out[seed] = outputs
    return out


class _Paths:
    models, forecasts, fold_metrics, horizon = "models", "forecasts", "fold_metrics", "horizon"


def test_no_seed_or_draw_learns_from_the_test_mission(tmp_path):
    clean = make_samples()
    poisoned = {k: v.copy() for k, v in clean.items()}
    test = poisoned["mission"] == "M1"
    unscored = test & ~poisoned["is_outage"]
    for name in ("imu", "dvl_past", "dvl_past_clean", "target"):
        poisoned[name][unscored] = np.nan  # never read at all
    poisoned["target"][test & poisoned["is_outage"]] += 1.0  # read by the scoring alone
    a = train_entries(clean, tmp_path / "a")
    b = train_entries(poisoned, tmp_path / "b")
    for seed in a:
        wa = torch.load(a[seed].model_dir / "best.ckpt", weights_only=True)["state_dict"]
        wb = torch.load(b[seed].model_dir / "best.ckpt", weights_only=True)["state_dict"]
        assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
        fa, fb = pd.read_csv(a[seed].forecasts), pd.read_csv(b[seed].forecasts)
        network = [c for c in fa.columns if c.startswith("st_beamsnet_")]
        assert fa[network].equals(fb[network]) and fa[network].notna().all().all()
        np.testing.assert_allclose(fb["vx_true"], fa["vx_true"] + 1.0, atol=1e-5)  # the scoring saw the shift


def test_every_draw_is_scored_and_draw_0_is_the_datasets_own(tmp_path):
    samples = make_samples()
    outputs = train_entries(samples, tmp_path, seeds=(1,), draws=3)[1]
    table = pd.read_csv(outputs.forecasts)
    n = int((samples["is_outage"] & (samples["mission"] == "M1")).sum())
    assert table["draw"].tolist() == [0] * n + [1] * n + [2] * n
    test = fold_samples(samples, make_folds(MISSIONS, ["M1"], 1)[0], "all")[2]
    draw0 = table[table["draw"] == 0]
    np.testing.assert_allclose(draw0[["ma_vx", "ma_vy", "ma_vz"]], test["dvl_past"].mean(axis=1), atol=1e-5)
    # Other draws measure the same clean vectors anew: MA moves, the truth does not.
    assert not np.allclose(table[table["draw"] == 1]["ma_vx"], draw0["ma_vx"])
    np.testing.assert_array_equal(table[table["draw"] == 2]["vx_true"].to_numpy(), draw0["vx_true"].to_numpy())


def test_the_validation_scores_read_the_validation_mission_alone(tmp_path):
    clean = make_samples()
    poisoned = {k: v.copy() for k, v in clean.items()}
    poisoned["target"][poisoned["mission"] == "M1"] += 1.0  # the test mission: scored, never a validation figure
    a = train_entries(clean, tmp_path / "a", seeds=(1,), validation=True)[1]
    b = train_entries(poisoned, tmp_path / "b", seeds=(1,), validation=True)[1]
    scores = json.loads(a.validation.read_text())
    assert a.validation.read_text() == b.validation.read_text()
    assert pd.read_csv(a.forecasts)["vx_true"].iloc[0] != pd.read_csv(b.forecasts)["vx_true"].iloc[0]
    fold = make_folds(MISSIONS, ["M1"], 1)[0]
    _, val, _ = fold_samples(clean, fold, "all")
    assert scores["missions"] == list(fold.val)
    ma = speed_metrics(val["target"], val["dvl_past"].mean(axis=1))["rmse"]
    assert scores["rmse_mps"]["ma"] == pytest.approx(ma, rel=1e-12)
    curves = scores["horizon"]["rmse_mps"]
    assert set(curves) >= {"st_beamsnet", "ma", "oracle"} and scores["horizon"]["outages"] >= 1
    assert all(len(c) == len(scores["horizon"]["steps"]) == 30 for c in curves.values())
    assert curves["ma"][-1] > curves["ma"][0]  # a forecast held through the outage drifts from the truth
    # MA-turn, fitted on the fit missions and scored on the validation mission through the run's own IMU window.
    turn = TurnModel.from_dict(scores["ma_turn"])
    fit, val_cut = (newest_imu(s, 2 * WINDOW) for s in fold_samples(clean, fold, "all")[:2])
    assert turn == fit_turn(fit, WINDOW) and turn.sway_m != 0
    assert scores["rmse_mps"]["ma_turn"] == pytest.approx(speed_metrics(val["target"], turn(val_cut))["rmse"], 1e-12)
    w = np.asarray(scores["combination_weights"])  # ST-BeamsNet + MA's weights: of the validation mission too
    assert w.shape == (30, 3) and ((0 <= w) & (w <= 1)).all()
    w_turn = np.asarray(scores["turn_weights"])  # ST-BeamsNet + MA-turn's, from MA-turn's errors
    assert w_turn.shape == (30, 3) and ((0 <= w_turn) & (w_turn <= 1)).all() and not np.array_equal(w, w_turn)
    # The validation mission's long outages, calibrated on themselves: what the navigate stage calibrates with.
    long = pd.read_csv(a.validation_horizon)
    assert a.validation_horizon.read_text() == b.validation_horizon.read_text()
    assert set(long["mission"]) == set(fold.val)
    z2 = (long[columns("st_beamsnet")].to_numpy() - long[true_columns()].to_numpy()) ** 2
    z2 /= long[std_columns("st_beamsnet")].to_numpy() ** 2
    np.testing.assert_allclose(pd.DataFrame(z2).groupby(long["step"].to_numpy()).mean(), 1.0, rtol=1e-3)
    assert (long[dof_columns("st_beamsnet")].to_numpy() >= 1).all()


def test_the_mission_scale_rescales_sigmas_from_the_measured_epochs_alone(tmp_path):
    samples = make_samples()
    plain = train_entries(samples, tmp_path / "plain", seeds=(1,), validation=True)[1]
    adapted = train_entries(samples, tmp_path / "adapted", seeds=(1,), validation=True, prior_epochs=30.0)[1]
    scores = json.loads(adapted.validation.read_text())
    assert scores["prior_epochs"] == 30.0 and "prior_epochs" not in json.loads(plain.validation.read_text())
    c = scores["residual_variance"]
    assert set(c) == {"st_beamsnet", "st_beamsnet_ma", "st_beamsnet_turn", "ma", "ma_turn", "kf"}
    # MA's one-step residual: the mean of the past vectors against the vector measured at every non-outage epoch
    # of the validation mission, under the residuals' own noise draw.
    fold = make_folds(MISSIONS, ["M1"], 1)[0]
    rows = np.isin(samples["mission"], fold.val) & ~samples["is_outage"]
    (mission,) = fold.val
    vector = unit_under_test(samples["target"][rows].astype(np.float64), NoiseConfig(), draw_rng(42, mission, MEASURED))
    expected = ((samples["dvl_past"][rows].mean(axis=1) - vector) ** 2).mean(axis=0)
    np.testing.assert_allclose(c["ma"], expected, rtol=1e-6)
    # Only the sigmas move: every forecast is the plain run's, and the test mission's MA sigmas differ by outage.
    a, b = pd.read_csv(plain.forecasts), pd.read_csv(adapted.forecasts)
    forecast = [c for m in ("st_beamsnet", "ma", "kf") for c in columns(m)]
    pd.testing.assert_frame_equal(a[forecast], b[forecast])
    ratio = b[std_columns("ma")].to_numpy() / a[std_columns("ma")].to_numpy()
    assert np.ptp(ratio, axis=0).min() > 0.01
