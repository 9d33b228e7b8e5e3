"""The hold-out: fresh missions, the development missions' axes, the frozen models scored on them, byte for byte."""

import json
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from stbeamsnet.config import compose, load_params, plain, to_dataclass
from stbeamsnet.data.dataset import DatasetConfig, OutageConfig, build_windows, make_dataset, mission_seed
from stbeamsnet.data.ingest import IngestConfig, ingest
from stbeamsnet.data.samples import load, select
from stbeamsnet.data.sensors import write_missions
from stbeamsnet.data.simulate import SimConfig
from stbeamsnet.data.split import fold_samples, make_split, newest_imu, read_folds, read_stats
from stbeamsnet.data.validity import epoch_validity
from stbeamsnet.errors import ConfigError, InputError
from stbeamsnet.evaluation.baselines import BASELINES
from stbeamsnet.evaluation.folds import FoldOutputs
from stbeamsnet.evaluation.forecasts import noise_draws
from stbeamsnet.evaluation.horizon import long_outages
from stbeamsnet.evaluation.kalman import KalmanFilter
from stbeamsnet.evaluation.turn import TurnModel
from stbeamsnet.holdout import (
    Development,
    HoldoutConfig,
    build_holdout,
    check_holdout,
    checkpoint,
    development_axes,
    fitted_beside,
    horizon_all,
    run_holdout,
    trained_models,
)
from stbeamsnet.holdout_scores import fold_nees_scales
from stbeamsnet.io import write_json
from stbeamsnet.model.network import ModelConfig
from stbeamsnet.model.settings import TrainConfig
from stbeamsnet.model.training import fit, forecast, load_module
from stbeamsnet.names import MODEL, columns, dof_columns, std_columns, true_columns
from stbeamsnet.navigation.consistency import MIN_DOF
from stbeamsnet.navigation.outages import NavigateConfig, navigation
from stbeamsnet.recursion import recursive_forecast
from stbeamsnet.reporting.holdout import RULE, TITLE, markdown
from stbeamsnet.reporting.spread import lowest_per_step

# Lightning's, of the checkpoint folders the train stage's fingerprint file shares and of its own internals
pytestmark = pytest.mark.filterwarnings("ignore:.*exists and is not empty", "ignore:.*LeafSpec")
ROOT = Path(__file__).resolve().parents[1]
SIM = replace(SimConfig(), n_missions=3, duration_s=80.0)  # the shortest missions whose axes choices agree
DATASET, OUTAGE, INGEST = DatasetConfig(), OutageConfig(), IngestConfig()
FOLDS = ("Trajectory1", "Trajectory2")
DRAWS = 2
MAX_S = 10  # the long outages' length: 6 of them in an 80 s mission
OUTAGE_S = (5, 10)  # the lengths navigated
QUICK = dict(target="residual", max_epochs=1, patience=1, batch_size=64, fresh_noise=False, threads=1)
QUICK.update(ema_decay=0.0, rollout=0.0, val_draws=1, schedule="constant", optimizer="adam", weight_decay=0.0)
# (setup, seed, model, train): a configured model seeing one DVL interval of IMU, the paper's two
KF = KalmanFilter((0.002,) * 3, (0.001,) * 3, (0.0001,) * 3, (1.0, 1.0, 1.0), 0.01, 100)  # a run's fitted filter
W = [[0.25, 0.5, 0.75]]  # ST-BeamsNet + MA's weights of the network at step 1, per axis
W_TURN = [[0.6, 0.7, 0.8]]  # ST-BeamsNet + MA-turn's
TURN = TurnModel(sway_m=-3.0, heave_m=-2.0, per=100)  # a run's fitted MA-turn
SCALES = {"st_beamsnet": [[4.0, 4.0, 9.0]], "ma": [[2.0, 2.0, 2.0]]}  # the variance scales, at step 1 and on
DOF = {"st_beamsnet": [[5.0, 6.0, 7.0]], "ma": [[9.0, 9.0, 9.0]]}  # their degrees of freedom
SETUPS = [
    ("configured", 42, ModelConfig(D=8, h=2, ffe=16, b=1, k=1, integrals=False, rotation=False, levelled=False), 2),
    ("paper", 7, ModelConfig(gamma=20, D=8, h=2, ffe=16, b=1, k=1, integrals=False, rotation=False, levelled=True), 2),
]


@pytest.fixture(scope="module")
def dev(tmp_path_factory):
    """Return a tiny development side: 3 simulated missions, their dataset (the axes chosen), 2 folds x (1 configured
    + 1 paper) trained models."""
    root = tmp_path_factory.mktemp("dev")
    write_missions(SIM, seed=42, out_dir=root / "raw")
    ingest(root / "raw", root / "ingested", INGEST)
    make_dataset(root / "ingested", root / "dataset", DATASET, OUTAGE, seed=42, window=INGEST.window)
    make_split(root / "dataset", root / "split", list(FOLDS), 1, "all")
    samples, folds = load(root / "dataset" / "samples.npz"), read_folds(root / "split")
    for fold in FOLDS:
        for setup, seed, model, intervals in SETUPS:
            train = replace(TrainConfig(), imu_intervals=intervals, **QUICK)
            fit_s, val_s, _ = fold_samples(samples, folds[fold], "all", intervals * INGEST.window)
            ckpt_dir = checkpoint(root / "models", fold, seed, setup).parent
            fit(fit_s, val_s, read_stats(root / "split", fold), model, train, seed, ckpt_dir=ckpt_dir, progress=False)
            if setup == "configured":  # what the train stage fits beside a configured run, as it writes it
                scores = root / "fold_metrics" / fold / f"seed{seed}.validation.json"
                scores.parent.mkdir(parents=True)
                fitted = {
                    "kf": KF.as_dict(),
                    "ma_turn": TURN.as_dict(),
                    "combination_weights": W,
                    "turn_weights": W_TURN,
                    "variance_scales": SCALES,
                    "variance_dof": DOF,
                }
                scores.write_text(json.dumps(fitted))
    return root, Development(
        seed=42,
        dataset_dir=root / "dataset",
        models_dir=root / "models",
        folds=FOLDS,
        seeds=(42,),
        paper_seeds=(7,),
        validation_dir=root / "fold_metrics",
    )


def holdout_cfg(folder: Path, seed: int = 1042) -> HoldoutConfig:
    return HoldoutConfig(
        seed=seed,
        n_missions=2,
        dir=str(folder / "holdout"),
        out_md=str(folder / "h.md"),
        out_json=str(folder / "h.json"),
    )


def score(cfg: HoldoutConfig, dev: Development) -> dict:
    return run_holdout(
        cfg,
        dev,
        SIM,
        INGEST,
        DATASET,
        OUTAGE,
        draws=DRAWS,
        resamples=100,
        commit="abc1234",
        max_s=MAX_S,
        navigate=NavigateConfig(OUTAGE_S),
    )


@pytest.fixture(scope="module")
def scored(dev, tmp_path_factory):
    root = tmp_path_factory.mktemp("holdout")
    cfg = holdout_cfg(root)
    return cfg, score(cfg, dev[1])


def test_the_holdout_section_of_conf_is_the_dataclass_and_params_yaml():
    cfg = compose(["~profile"])
    assert to_dataclass(HoldoutConfig, cfg.holdout, "holdout") == HoldoutConfig()
    assert load_params()["holdout"] == plain(compose())["holdout"]


def test_the_holdout_missions_are_fresh_ones_of_the_same_simulator(dev, scored):
    root, _ = dev
    cfg, result = scored
    assert list(result["missions"]) == ["Holdout1", "Holdout2"]
    assert sorted(p.name for p in (Path(cfg.dir) / "ingested").iterdir()) == ["Holdout1.parquet", "Holdout2.parquet"]
    for k in (1, 2):
        new = np.loadtxt(Path(cfg.dir) / "raw" / f"Trajectory{k}" / f"GT_trajectory{k}.csv", delimiter=",", skiprows=1)
        for j in (1, 2, 3):
            old = np.loadtxt(root / "raw" / f"Trajectory{j}" / f"GT_trajectory{j}.csv", delimiter=",", skiprows=1)
            assert new.shape == old.shape  # the same simulate.*: as long, as often sampled
            assert not np.allclose(new[:, 1:], old[:, 1:])  # another trajectory


def test_the_holdout_is_levelled_with_the_development_axes_and_noised_by_its_own_seed(dev, tmp_path):
    root, _ = dev
    dataset = tmp_path / "dataset"
    shutil.copytree(root / "dataset", dataset)
    summary = json.loads((dataset / "summary.json").read_text())
    assert summary["levelling_axes"] == [1.0, 1.0, 1.0]  # what the simulated missions choose
    summary["levelling_axes"] = [1.0, -1.0, 1.0]  # a development side that chose otherwise
    (dataset / "summary.json").write_text(json.dumps(summary))
    axes = development_axes(dataset, DATASET, OUTAGE, 42, INGEST.window)
    cfg = holdout_cfg(tmp_path)
    built = build_holdout(cfg, SIM, INGEST, DATASET, OUTAGE, axes)
    assert built["levelling_axes"] == [1.0, -1.0, 1.0] and built["levelling_axes_error"] == {}  # chose nothing
    samples = load(Path(cfg.dir) / "dataset" / "samples.npz")
    table = pd.read_parquet(Path(cfg.dir) / "ingested" / "Holdout1.parquet")
    ok = epoch_validity(table, "Holdout1")

    def windows(seed, signs):
        return build_windows(table, "Holdout1", DATASET, OUTAGE, mission_seed(seed, "Holdout1"), 100, ok, signs)

    ours, mine = select(samples, samples["mission"] == "Holdout1"), windows(1042, (1.0, -1.0, 1.0))
    assert np.array_equal(ours["imu"], mine["imu"]) and np.array_equal(ours["dvl_past"], mine["dvl_past"])
    assert not np.array_equal(ours["imu"][:, :, 6:], windows(1042, (1.0, 1.0, 1.0))["imu"][:, :, 6:])
    assert not np.array_equal(ours["dvl_past"], windows(42, (1.0, -1.0, 1.0))["dvl_past"])  # not the dev seed


def test_a_dataset_of_another_configuration_is_refused(dev):
    root, _ = dev
    with pytest.raises(InputError, match=r"summary\.json: written with another outage .* run `dvc repro` first"):
        development_axes(root / "dataset", DATASET, replace(OUTAGE, period_s=5), 42, INGEST.window)


def test_the_same_seed_gives_the_same_bytes(dev, scored, tmp_path):
    cfg, _ = scored
    again = holdout_cfg(tmp_path)
    score(again, dev[1])
    assert Path(again.out_json).read_bytes() == Path(cfg.out_json).read_bytes()
    assert Path(again.out_md).read_bytes() == Path(cfg.out_md).read_bytes()
    score(cfg, dev[1])  # the same models scored again under the same seed: allowed, and the same
    assert Path(again.out_json).read_bytes() == Path(cfg.out_json).read_bytes()


def test_the_pooled_rmse_is_the_one_of_the_forecasts(dev, scored):
    _, development = dev
    cfg, result = scored
    samples = load(Path(cfg.dir) / "dataset" / "samples.npz")
    drawn = noise_draws(select(samples, samples["is_outage"]), DATASET.noise, DRAWS, 1042)
    truth = np.linalg.norm(drawn[0]["target"].astype(np.float64), axis=1)

    def pooled(forecasts):
        return float(np.sqrt(np.mean([(np.linalg.norm(f, axis=1) - truth) ** 2 for f in forecasts])))

    assert result["methods"]["ma"]["rmse"] == pytest.approx(
        pooled([d["dvl_past"].astype(np.float64).mean(axis=1) for d in drawn]), 1e-12
    )
    modules = {name: load_module(path) for _, name, path in trained_models(development)}
    nets = {  # outages of one epoch: every forecast a one-shot one
        name: [forecast(m, newest_imu(d, m.hparams.imu_len)["imu"], d["dvl_past"]) for d in drawn]
        for name, m in modules.items()
    }
    configured = [nets[n] for n in result["models"]["st_beamsnet"]]
    assert result["models"]["st_beamsnet"] == ["Trajectory1/seed42", "Trajectory2/seed42"]
    assert result["methods"]["st_beamsnet"]["rmse"] == pytest.approx(pooled(sum(configured, [])), 1e-9)
    ensemble = [np.mean([c[d] for c in configured], axis=0) for d in range(DRAWS)]
    assert result["methods"]["st_beamsnet_ens"]["rmse"] == pytest.approx(pooled(ensemble), 1e-9)
    paper = sum((nets[n] for n in result["models"]["st_beamsnet_paper"]), [])
    assert result["methods"]["st_beamsnet_paper"]["rmse"] == pytest.approx(pooled(paper), 1e-9)
    # The configured runs' Kalman filters, MA-turn and ST-BeamsNet + MA-turn, with what each run fitted beside it.
    step = np.zeros(len(truth), dtype=int)  # outages of one epoch
    kf = [recursive_forecast(KF, newest_imu(d, modules[n].hparams.imu_len)["imu"], d["dvl_past"], step)
          for n in result["models"]["st_beamsnet"] for d in drawn]  # fmt: skip
    assert result["methods"]["kf"]["rmse"] == pytest.approx(pooled(kf), 1e-9)
    turn = [TURN({"imu": newest_imu(d, modules[n].hparams.imu_len)["imu"], "dvl_past": d["dvl_past"]})
            for n in result["models"]["st_beamsnet"] for d in drawn]  # fmt: skip
    assert result["methods"]["ma_turn"]["rmse"] == pytest.approx(pooled(turn), 1e-9)
    ma_v = [d["dvl_past"].astype(np.float64).mean(axis=1) for d in drawn]
    for name, weights, partner in (
        ("st_beamsnet_ma", W, lambda i, d: ma_v[d]),
        ("st_beamsnet_turn", W_TURN, lambda i, d: turn[i * DRAWS + d]),
    ):
        w = np.asarray(weights[0])
        combined = [w * c[d] + (1 - w) * partner(i, d) for i, c in enumerate(configured) for d in range(DRAWS)]
        assert result["methods"][name]["rmse"] == pytest.approx(pooled(combined), 1e-9)
        assert len(result["methods"][name]["per_model_rmse"]) == len(configured)
    ma, net = result["methods"]["ma"], result["methods"]["st_beamsnet"]
    assert net["vs_ma_pct"] == pytest.approx(100 * (1 - net["rmse"] / ma["rmse"]))
    assert net["across_missions"]["missions"] == 2 and "across_missions" not in ma


def test_the_long_outages_are_every_method_recursively_through_the_holdouts_outages(dev, scored):
    _, development = dev
    cfg, result = scored
    horizon = result["horizon"]
    samples = load(Path(cfg.dir) / "dataset" / "samples.npz")
    assert horizon["steps"] == list(range(1, MAX_S + 1)) and horizon["outages"] == 12  # 6 in each 80 s mission
    modules = {name: load_module(path) for _, name, path in trained_models(development)}

    def recursed(f, imu_len):
        drawn = noise_draws(long_outages(newest_imu(samples, imu_len), MAX_S), DATASET.noise, DRAWS, 1042)
        return drawn[0], [recursive_forecast(f, d["imu"], d["dvl_past"], d["step"]) for d in drawn]

    def per_step(truth, forecasts):  # the speed RMSE at each step, every model and draw pooled
        speed = np.linalg.norm(truth["target"].astype(np.float64), axis=1)
        e = np.concatenate([np.linalg.norm(np.asarray(v, np.float64), axis=1) - speed for v in forecasts])
        step = np.tile(truth["step"], len(forecasts))
        return [float(np.sqrt(np.mean(e[step == s] ** 2))) for s in range(MAX_S)]

    truth, ma = recursed(BASELINES["ma"], 8)
    assert horizon["methods"]["ma"]["rmse"] == pytest.approx(per_step(truth, ma), rel=1e-9)
    nets = {}
    for name in result["models"]["st_beamsnet"] + result["models"]["st_beamsnet_paper"]:
        m = modules[name]
        nets[name] = recursed(lambda b, m=m: forecast(m, b["imu"], b["dvl_past"]), m.hparams.imu_len)[1]
    configured = sum((nets[n] for n in result["models"]["st_beamsnet"]), [])
    assert horizon["methods"]["st_beamsnet"]["rmse"] == pytest.approx(per_step(truth, configured), rel=1e-5)
    ensemble = [np.mean([nets[n][d] for n in result["models"]["st_beamsnet"]], axis=0) for d in range(DRAWS)]
    assert horizon["methods"]["st_beamsnet_ens"]["rmse"] == pytest.approx(per_step(truth, ensemble), rel=1e-5)
    paper = sum((nets[n] for n in result["models"]["st_beamsnet_paper"]), [])
    assert horizon["methods"]["st_beamsnet_paper"]["rmse"] == pytest.approx(per_step(truth, paper), rel=1e-5)
    assert horizon["methods"]["kf"]["rmse"] == pytest.approx(per_step(truth, recursed(KF, 200)[1] * 2), rel=1e-9)
    turn = per_step(truth, recursed(TURN, 200)[1] * 2)  # the configured runs' window: two intervals
    assert horizon["methods"]["ma_turn"]["rmse"] == pytest.approx(turn, rel=1e-9)
    assert set(horizon["methods"]) >= {"st_beamsnet_ma", "st_beamsnet_turn", "ma_turn", "oracle", "last", "linear"}
    assert all(len(v["position_rms_m"]) == MAX_S for v in horizon["methods"].values())
    # The oracle's error is its measurement errors' mean, whatever the step: below every forecaster's at the last.
    last = {m: v["rmse"][-1] for m, v in horizon["methods"].items()}
    assert last["oracle"] < min(v for m, v in last.items() if m != "oracle")


def stage_layout(dev, scored, root: Path) -> tuple[list[tuple[pd.DataFrame, KalmanFilter]], list[str]]:
    """Return each configured run's hold-out table and filter, and the folds under which `root` holds them per
    mission, laid out as the train stage writes a test mission's (horizon/, validation/), for the navigate stage."""
    _, development = dev
    cfg, _ = scored
    samples = load(Path(cfg.dir) / "dataset" / "samples.npz")
    models = trained_models(development)
    named = [(m, load_module(path)) for m, _, path in models]
    _, runs = horizon_all(samples, named, DATASET.noise, DRAWS, cfg.seed, MAX_S, fitted_beside(development, models))
    folds = []
    for i, (table, kf) in enumerate(runs):
        for mission, rows in table.groupby("mission", sort=False):
            folds.append(f"run{i}_{mission}")
            (root / "horizon" / folds[-1]).mkdir(parents=True)
            rows.to_csv(root / "horizon" / folds[-1] / "seed42.csv", index=False)
            rows.to_csv(root / "horizon" / folds[-1] / "seed42.validation.csv", index=False)  # calibrates on itself
            write_json(root / "validation" / folds[-1] / "seed42.validation.json", {"kf": kf.as_dict()})
    return runs, folds


def stage_navigation(scored, root: Path, folds: list[str], ingested: Path | None = None) -> dict:
    """Return the navigate stage's `navigation()` of a `stage_layout`, the GT from `ingested` (the hold-out's)."""
    cfg, _ = scored
    samples = load(Path(cfg.dir) / "dataset" / "samples.npz")
    ingested = ingested or Path(cfg.dir) / "ingested"
    return navigation(
        root / "horizon", root / "validation", ingested, samples, folds, [42], [], NavigateConfig(OUTAGE_S)
    )


def test_the_holdout_navigates_each_configured_runs_outages_as_the_navigate_stage_does(dev, scored, tmp_path):
    _, result = scored
    runs, folds = stage_layout(dev, scored, tmp_path)
    assert len(runs) == len(FOLDS)  # the configured runs: one seed per fold
    stage = stage_navigation(scored, tmp_path, folds)
    tracks = result["navigation"]["tracks"]
    assert (
        list(tracks)
        == list(stage["tracks"])
        == ["st_beamsnet", "st_beamsnet_ma", "st_beamsnet_turn", "ma", "ma_turn", "ins", "dvl"]
    )
    for track, v in tracks.items():
        for L in map(str, OUTAGE_S):
            for key in ("final_m", "rms_m", "final_pct", "velocity_rmse_mps"):
                assert v[L][key] == pytest.approx(stage["tracks"][track][L][key], rel=1e-9), (track, L, key)
            # No navigation.json beside this development side: the hold-out's covariance as the EKF gives it.
            assert v[L]["nees"] == pytest.approx(stage["tracks"][track][L]["nees_raw"], rel=1e-9)
            # The stage calibrated each track's covariance on these same outages: their mean NEES over 2 times its
            # predictive factor, 1 to MIN_DOF / (MIN_DOF - 2), so that their mean NEES is 2 over that factor.
            assert 2 / (MIN_DOF / (MIN_DOF - 2)) - 1e-9 <= stage["tracks"][track][L]["nees"] < 2.0
            assert v[L]["outages"] == 12 * DRAWS * len(FOLDS)  # every outage, draw and run
    assert tracks["dvl"]["10"]["final_m"] < 0.2 * tracks["ins"]["10"]["final_m"]  # the true DVL's floor
    assert result["navigation"]["folds"] is None  # no navigate stage ran beside this development side
    assert result["navigation"]["nees_calibrated"] is False
    # With the stage's navigation.json, each run takes its own fold's scales; one the stage did not score is named.
    write_json(tmp_path / "navigation.json", {"nees_scales": stage["nees_scales"]})
    assert fold_nees_scales(tmp_path / "navigation.json", folds[::-1]) == [stage["nees_scales"][f] for f in folds[::-1]]
    with pytest.raises(InputError, match=r"navigation.json: no NEES scales of fold Trajectory9; rerun the navigate"):
        fold_nees_scales(tmp_path / "navigation.json", [folds[0], "Trajectory9"])
    assert result["navigation"]["gt_clock"] is None  # this development side names no ingested missions


def test_the_holdout_scores_the_coverage_of_each_runs_calibrated_t_intervals(dev, scored, tmp_path):
    _, result = scored
    runs, _ = stage_layout(dev, scored, tmp_path)
    coverage = result["coverage"]
    assert coverage["steps"] == [1, 10] and coverage["folds"] is None  # MAX_S = 10; no evaluate stage beside
    assert set(coverage["methods"]) >= {"st_beamsnet", "st_beamsnet_ma", "st_beamsnet_turn", "ma", "kf", "ma_turn"}
    # Computed anew from every run's table: the errors inside sigma times the t quantile of the run's DOF.
    rows = pd.concat([t[t["step"] == 10] for t, _ in runs])
    e = np.abs(rows[columns(MODEL)].to_numpy() - rows[true_columns()].to_numpy())
    nu = rows[dof_columns(MODEL)].to_numpy()
    assert set(np.unique(nu)) == {5.0, 6.0, 7.0}  # DOF: the runs' validation degrees of freedom, per axis
    inside = e <= stats.t.ppf(0.5 + 0.9545 / 2, nu) * rows[std_columns(MODEL)].to_numpy()
    assert coverage["methods"][MODEL]["10"]["coverage_95"]["pooled"] == pytest.approx(inside.mean(), rel=1e-12)
    assert "## How sure each forecast is" in Path(scored[0].out_md).read_text()


def late_gt(src: Path, dst: Path, attitude_s: float, position_s: float) -> None:
    """Copy the ingested missions with their GT logged late: the attitude attitude_s, the position and the velocity
    position_s after the vehicle's (each column interpolated at t - late, the yaw unwrapped)."""
    dst.mkdir()
    for path in sorted(src.glob("*.parquet")):
        table = pd.read_parquet(path)
        t = table["t_s"].to_numpy()
        for late, names in ((attitude_s, ("roll", "pitch", "yaw")), (position_s, ("lat", "lon", "alt", "vn", "ve"))):
            for name in names:
                values = table[f"gt_{name}"].to_numpy()
                table[f"gt_{name}"] = np.interp(t - late, t, np.unwrap(values) if name == "yaw" else values)
        table.to_parquet(dst / path.name)


def test_a_gt_logged_late_is_read_at_the_dvls_clock_by_the_offsets_of_the_other_missions(dev, scored, tmp_path):
    _, folds = stage_layout(dev, scored, tmp_path)
    cfg, _ = scored
    as_simulated = stage_navigation(scored, tmp_path, folds)
    late_gt(Path(cfg.dir) / "ingested", tmp_path / "late", 1.5, 0.7)
    late = stage_navigation(scored, tmp_path, folds, tmp_path / "late")
    for fold in folds:
        assert as_simulated["gt_clocks"][fold]["attitude_s"] == as_simulated["gt_clocks"][fold]["position_s"] == 0
        assert late["gt_clocks"][fold]["attitude_s"] == pytest.approx(1.5, abs=0.11), fold
        assert late["gt_clocks"][fold]["position_s"] == pytest.approx(0.7, abs=0.11), fold
        misfit = late["gt_clocks"][fold]["dvl_misfit_mps"]
        assert misfit["as_read"] < 0.5 * misfit["as_stamped"]
    # Read at the offsets, the true DVL's floor and every track come back to what they are on the GT's own clock.
    for track, v in late["tracks"].items():
        for L in map(str, OUTAGE_S):
            assert v[L]["final_m"] == pytest.approx(as_simulated["tracks"][track][L]["final_m"], rel=0.2, abs=0.05)


def test_a_missing_model_is_named_in_one_line(dev):
    _, development = dev
    missing = checkpoint(development.models_dir, "Trajectory1", 43)
    with pytest.raises(InputError) as err:
        trained_models(replace(development, seeds=(42, 43)))
    assert str(err.value) == (
        f"{missing}: missing trained model (st_beamsnet, fold Trajectory1, seed 43); run `dvc repro` first"
    )


def test_validation_scores_without_what_the_holdout_needs_are_named_in_one_line(dev, tmp_path):
    _, development = dev
    models = trained_models(development)
    for missing in ("variance_scales", "variance_dof", "ma_turn", "turn_weights"):  # what older train stages wrote
        for fold in FOLDS:
            scores = json.loads((development.validation_dir / fold / "seed42.validation.json").read_text())
            del scores[missing]
            write_json(tmp_path / missing / fold / "seed42.validation.json", scores)
        with pytest.raises(InputError) as err:
            fitted_beside(replace(development, validation_dir=tmp_path / missing), models)
        assert str(err.value) == (
            f"{tmp_path / missing / FOLDS[0] / 'seed42.validation.json'}: no Kalman filter, MA-turn, combination fit, "
            "variance scales or their degrees of freedom: written by an older train stage"
        )


def test_the_checkpoints_are_where_the_train_stage_writes_them():
    paths = SimpleNamespace(models="m", forecasts="f", fold_metrics="fm", horizon="h")
    for setup in ("configured", "paper"):
        assert checkpoint(Path("m"), "T1", 43, setup) == FoldOutputs.under(
            Path(""), paths, "T1", 43, setup
        ).model_dir / ("best.ckpt")


def test_a_seed_that_scored_other_models_or_the_folds_missions_is_refused(dev, scored, tmp_path):
    _, development = dev
    cfg, result = scored
    stale = tmp_path / "h.json"
    stale.write_text(json.dumps({**result, "models_sha256": "0" * 64}))
    with pytest.raises(ConfigError, match=r"holdout\.seed=1042 already scored other models .* a new holdout\.seed"):
        score(replace(cfg, out_json=str(stale), dir=str(tmp_path / "holdout")), development)
    assert not (tmp_path / "holdout").exists()  # refused before a mission was drawn
    with pytest.raises(ConfigError, match=r"holdout\.seed=42 is the configuration's seed"):
        check_holdout(HoldoutConfig(seed=42), dev_seed=42)


def test_the_report_separates_the_folds_from_the_missions_no_choice_has_seen(scored):
    cfg, result = scored
    text = Path(cfg.out_md).read_text()
    assert text == markdown(result) and text.startswith(f"# {TITLE}\n")
    assert "holdout.seed = 1042" in text and "commit abc1234" in text and RULE in text
    assert "| ST-BeamsNet | n/a | n/a |" in text  # no folds' metrics given
    folds = {m: {"rmse": 0.05, "vs_ma_pct": 12.5} for m in result["methods"]}
    text = markdown({**result, "folds": folds})
    ours = result["methods"]["st_beamsnet"]
    assert f"| ST-BeamsNet | 0.0500 | +12.5 | {ours['rmse']:.4f} | {ours['vs_ma_pct']:+.1f} |" in text
    assert "the folds that shaped the configuration" in text and "missions no choice has seen" in text
    ma = result["horizon"]["methods"]["ma"]["rmse"]
    assert f"## Long outages of {MAX_S} s" in text and "## Navigating through the outages" in text
    assert f"| MA | n/a | n/a | {ma[0]:.3f} | {ma[-1]:.3f} |" in text  # at 1 and 10 s; no folds' horizon.json given
    won = sum(st for _, st in lowest_per_step(result["horizon"], result["navigation"]))
    assert f"an ST-BeamsNet one has the lowest speed RMSE at {won} of the {MAX_S} steps" in text
    last = str(result["navigation"]["outage_s"][-1])
    for scores in result["navigation"]["tracks"].values():  # each track's NEES beside its own bounds
        low, high = scores[last]["nees_bounds"]
        value = f"{scores[last]['nees']:.2f}"
        cell = f"**{value}**" if low <= scores[last]["nees"] <= high else value
        assert f"| {cell} ({low:.2f} .. {high:.2f}) |" in text
        assert scores[last]["independent_outages"] <= scores[last]["outages"]


def test_make_holdout_runs_the_entry_point():
    out = subprocess.run(
        ["make", "--no-print-directory", "-n", "holdout"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    assert out.strip().splitlines()[-1].endswith("python -m pipeline.holdout")
