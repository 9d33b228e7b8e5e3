import copy
import json
import math
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from stbeamsnet.errors import InputError
from stbeamsnet.evaluation.evaluate import EvaluateConfig, evaluate
from stbeamsnet.evaluation.missions import across_missions
from stbeamsnet.io import write_json
from stbeamsnet.reporting import verdict as verdict_report
from stbeamsnet.reporting.inputs import ReportPaths, read_inputs, read_truth
from stbeamsnet.reporting.numbers import PAPER_TABLE2, fmt, gain, methods
from stbeamsnet.reporting.report import write_report

ROOT = Path(__file__).resolve().parents[2]
FOLDS = ("Trajectory1", "Trajectory2")
# "zeta" stands for a method added later: the report must list it without being told.
NOISE = {"st_beamsnet": 0.03, "ma": 0.05, "last": 0.08, "zeta": 0.04, "oracle": 0.02}
# The report's method rows of these inputs (no paper setup), by label, in order.
METHOD_ROWS = {
    "ST-BeamsNet": "st_beamsnet",
    "ST-BeamsNet (ensemble)": "st_beamsnet_ens",
    "MA": "ma",
    "last": "last",
    "zeta": "zeta",
    "oracle": "oracle",
}


def forecasts(fold: str, fold_number: int, seed: int, draws: int = 2, n: int = 14) -> pd.DataFrame:
    """Return a train entry's forecasts file: a slowly turning 1.5 m/s truth, each method noisier, under `draws`
    noise draws; the network's noise also depends on its training seed, the others' only on the draw."""
    t = 4.0 * np.arange(1, n + 1)
    v = np.stack([1.5 + 0.2 * np.sin(t / 9), 0.1 * np.cos(t / 5), 0.02 * np.sin(t / 3)], axis=1)
    tables = []
    for draw in range(draws):
        table = {
            "mission": [fold] * n,
            "t_s": t,
            "draw": [draw] * n,
            "vx_true": v[:, 0],
            "vy_true": v[:, 1],
            "vz_true": v[:, 2],
        }
        for m, s in NOISE.items():
            rng = np.random.default_rng([fold_number, draw, seed if m == "st_beamsnet" else 99, len(m)])
            f = v + rng.normal(scale=s, size=v.shape) + (0.01 if m == "ma" else 0.0)
            table.update({f"{m}_vx": f[:, 0], f"{m}_vy": f[:, 1], f"{m}_vz": f[:, 2]})
        tables.append(pd.DataFrame(table))
    return pd.concat(tables, ignore_index=True)


SEEDS = (0, 1)
SCORING = EvaluateConfig(noise_draws=2, bootstrap=200, block_epochs=5)


def make_inputs(root: Path) -> Path:
    """Write the stage outputs the report reads under `root`, the way the pipeline writes them: the train entries'
    forecasts, then the evaluate stage's metrics.json and predictions."""
    for i, fold in enumerate(FOLDS):
        for seed in SEEDS:
            path = root / "reports" / "forecasts" / fold / f"seed{seed}.csv"
            path.parent.mkdir(parents=True, exist_ok=True)
            forecasts(fold, i, seed).to_csv(path, index=False, float_format="%.6f")
    evaluate(
        root / "reports" / "forecasts",
        list(FOLDS),
        list(SEEDS),
        [],
        SCORING,
        42,
        root / "reports" / "metrics.json",
        root / "reports" / "predictions",
    )
    # samples.npz: every epoch of each mission (the outage ones every 4th), the clean target.
    t = np.concatenate([np.arange(1.0, 57.0) for _ in FOLDS])
    mission = np.repeat(np.array(FOLDS), 56)
    target = np.stack([1.5 + 0.2 * np.sin(t / 9), 0.1 * np.cos(t / 5), 0.02 * np.sin(t / 3)], axis=1)
    (root / "data" / "dataset").mkdir(parents=True)
    np.savez(
        root / "data" / "dataset" / "samples.npz",
        mission=mission,
        t_s=t,
        target=target.astype(np.float32),
        is_outage=(t % 4 == 0),
    )
    write_json(
        root / "data" / "dataset" / "summary.json",
        {
            "missions": [
                {
                    "mission": f,
                    "epochs": 57,
                    "duration_s": 56.0,
                    "samples": 56,
                    "outage_epochs": 14,
                    "mean_speed_mps": 1.5,
                }
                for f in FOLDS
            ],
            "n_samples": 112,
            "n_outage": 28,
            "window": 100,
            "dataset": {
                "n_past": 3,
                "train_on": "all",
                "noise": {"theta_deg": 20.0, "scale_factor": 0.007, "bias_mps": 0.0001, "std_mps": 0.042},
            },
            "outage": {"period_s": 4, "length_s": 1},
            "seed": 42,
        },
    )
    return root


def write_tuning(root: Path) -> None:
    """Write the tune stage's outputs as pipeline.tune does (summary, best parameters, trials, figure)."""
    tuning = root / "reports" / "tuning"
    tuning.mkdir(parents=True)
    heldout = {
        k: {
            "rmse": r,
            "mae": r / 2,
            "rmse_pct": 10 * r,
            "mae_pct": 5 * r,
            "r2": 0.9,
            "vaf": 91.0,
            "vec_rmse": {"x": r, "y": r, "z": r},
        }
        for k, r in (("tuned", 0.041), ("configured", 0.052), ("ma", 0.061))
    }
    write_json(
        tuning / "summary.json",
        {
            "study": "st-beamsnet-Trajectory1-abc",
            "fold": "Trajectory1",
            "n_trials": 5,
            "trials": {"run": 5, "complete": 3, "pruned": 2, "failed": 0},
            "best": {
                "trial": 3,
                "val_loss": 0.123456,
                "params": {
                    "alpha": 3,
                    "beta": 2,
                    "gamma": 1,
                    "D": 64,
                    "h": 4,
                    "ffe": 128,
                    "b": 3,
                    "k": 2,
                    "lr": 0.0012345,
                },
            },
            "importance": {"lr": 0.7, "D": 0.3},
            "heldout": heldout,
        },
    )
    (tuning / "best_params.yaml").write_text(
        yaml.safe_dump({"overrides": "model.alpha=3 model.D=64 train.lr=0.0012345"})
    )
    pd.DataFrame(
        {
            "number": [0, 1, 2, 3, 4],
            "state": ["COMPLETE", "PRUNED", "COMPLETE", "COMPLETE", "PRUNED"],
            "value": [0.3, None, 0.2, 0.123456, None],
            "alpha": [1, 2, 2, 3, 1],
            "lr": [1e-3] * 5,
        }
    ).to_csv(tuning / "trials.csv", index=False)
    figures = root / "reports" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    (figures / "tuning_importance.png").write_bytes(b"\x89PNG importance")


def run_report(root: Path, params: dict | None = None) -> tuple[ReportPaths, dict]:
    """Write the report from the outputs under `root`; return its paths and metrics.json."""
    inputs = read_inputs(
        root / "reports/metrics.json",
        root / "reports/predictions",
        root / "data/dataset",
        root / "reports/tuning",
        root / "reports/figures",
        root / "reports/calibration.json",
        params=params or {"profile_name": "tiny", "seed": 42, "model": {"alpha": 2, "D": 16}, "train": {"lr": 0.001}},
        provenance={"git commit": "abc123", "seed": "42"},
    )
    paths = ReportPaths.under(root / "reports", root / "reports/figures")
    write_report(inputs, paths)
    return paths, inputs.metrics


def md_tables(markdown: str) -> dict[str, list[list[dict]]]:
    """Return heading -> its tables, each a list of rows {header: cell} with bold marks removed."""
    out, heading, rows, header = {}, None, None, None
    for line in markdown.splitlines() + [""]:
        if line.startswith("#"):
            heading = line.lstrip("#").strip()
            out.setdefault(heading, [])
        if line.startswith("|"):
            cells = [c.strip().replace("**", "") for c in line.strip("|").split(" | ")]
            if header is None:
                header, rows = cells, []
            elif not set(line) <= set("|-: "):
                rows.append(dict(zip(header, cells)))
        elif header is not None:
            out[heading].append(rows)
            header = None
    return out


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = make_inputs(tmp_path_factory.mktemp("report"))
    paths, metrics = run_report(root)
    return root, paths, metrics, paths.markdown.read_text()


def test_methods_put_st_beamsnet_first_ma_second_and_keep_new_ones():
    metrics = {"overall": {"last": {}, "ma": {}, "zeta": {}, "st_beamsnet": {}}}
    assert methods(metrics) == ["st_beamsnet", "ma", "last", "zeta"]


def test_gain_is_positive_when_better_than_ma():
    assert gain(0.098, 0.134, higher_is_better=False) == pytest.approx(100 * 0.036 / 0.134)  # the paper's 26.9 %
    assert gain(0.978, 0.968, higher_is_better=True) == pytest.approx(100 * 0.010 / 0.968)
    assert gain(0.2, 0.1, higher_is_better=False) == pytest.approx(-100.0)
    assert math.isnan(gain(0.1, 0.0, higher_is_better=False))


def test_table2_agrees_with_metrics_json_at_the_printed_precision(report):
    _, _, metrics, md = report
    (rows,) = md_tables(md)["Comparison with the moving average (Table 2)"]
    overall = metrics["overall"]
    columns = {
        "ST-BeamsNet": "st_beamsnet",
        "ST-BeamsNet (ensemble)": "st_beamsnet_ens",
        "MA": "ma",
        "last": "last",
        "zeta": "zeta",
    }
    keys = {
        "RMSE [m/s]": ("rmse", 4, False),
        "RMSE [%]": ("rmse_pct", 3, False),
        "MAE [m/s]": ("mae", 4, False),
        "MAE [%]": ("mae_pct", 3, False),
        "R^2": ("r2", 4, True),
        "VAF [%]": ("vaf", 3, True),
    }
    assert [r["metric"] for r in rows[:6]] == list(keys)
    for row in rows[:6]:
        key, d, higher = keys[row["metric"]]
        for header, m in columns.items():
            assert row[header] == f"{overall[m][key]:.{d}f}"
        for header, m in (("ST-BeamsNet", "st_beamsnet"), ("last", "last"), ("zeta", "zeta")):
            assert row[f"{header} vs MA [%]"] == fmt(gain(overall[m][key], overall["ma"][key], higher), 1)
        assert row["paper ST-BeamsNet"] == f"{PAPER_TABLE2['st_beamsnet'][key]:.3f}"
        assert row["paper MA"] == f"{PAPER_TABLE2['ma'][key]:.3f}"
    for row, axis in zip(rows[6:], "xyz"):
        assert row["metric"] == f"RMSE v_{axis} [m/s]"
        assert row["MA"] == f"{overall['ma']['vec_rmse'][axis]:.4f}"
    # The noise levels decide the order: the ensemble of two seeds is best (the oracle is no competitor), in bold.
    line = next(line for line in md.splitlines() if line.startswith("| RMSE [m/s]"))
    assert f"**{overall['st_beamsnet_ens']['rmse']:.4f}**" in line and f"**{overall['ma']['rmse']:.4f}**" not in line
    assert f"**{overall['oracle']['rmse']:.4f}**" not in line
    assert f"{gain(overall['st_beamsnet']['rmse'], overall['ma']['rmse'], False):.1f} % better" in md


def test_fold_table_agrees_with_metrics_json_and_the_predictions(report):
    root, _, metrics, md = report
    (rows,) = md_tables(md)["Leave-one-mission-out folds"]
    by_name = {r["test mission"]: r for r in rows}
    for fold in FOLDS:
        row = by_name[fold]
        assert row["outage epochs"] == str(len(pd.read_csv(root / f"reports/predictions/{fold}.csv")))
        assert row["ST-BeamsNet RMSE [m/s]"] == f"{metrics['folds'][fold]['st_beamsnet']['rmse']:.4f}"
        assert row["zeta RMSE [m/s]"] == f"{metrics['folds'][fold]['zeta']['rmse']:.4f}"
    for name, key in (("mean over folds", "fold_mean"), ("std over folds", "fold_std")):
        assert by_name[name]["MA RMSE [m/s]"] == f"{metrics['overall']['ma'][key]['rmse']:.4f}"
    per_fold = [
        gain(metrics["folds"][f]["st_beamsnet"]["rmse"], metrics["folds"][f]["ma"]["rmse"], False) for f in FOLDS
    ]
    assert by_name["mean over folds"]["ST-BeamsNet vs MA [%]"] == f"{np.mean(per_fold):.1f}"
    assert by_name["all outage epochs"]["outage epochs"] == "28"
    assert by_name["all outage epochs"]["last RMSE [m/s]"] == f"{metrics['overall']['last']['rmse']:.4f}"


def test_error_density_stats_agree_with_the_predictions(report):
    root, paths, _, md = report
    (rows,) = md_tables(md)["Speed error density (Fig. 4)"]
    tables = pd.concat([pd.read_csv(root / f"reports/predictions/{f}.csv") for f in FOLDS])
    s_true = np.linalg.norm(tables[["vx_true", "vy_true", "vz_true"]].to_numpy(), axis=1)
    names = METHOD_ROWS
    assert [r["method"] for r in rows] == list(names)
    for row in rows:
        m = names[row["method"]]
        e = np.linalg.norm(tables[[f"{m}_vx", f"{m}_vy", f"{m}_vz"]].to_numpy(), axis=1) - s_true
        assert row["mean [m/s]"] == f"{e.mean():.4f}"
        assert row["variance [(m/s)^2]"] == f"{e.var():.5f}"
    assert [r["paper mean [m/s]"] for r in rows] == ["0.022", "-", "0.028", "-", "-", "-"]
    assert paths.density_figure.exists() and "](figures/error_density.png)" in md
    # The dvc plots CSV holds a density (integrates to about one) of the two methods of Fig. 4.
    density = pd.read_csv(paths.plots / "error_density.csv")
    assert list(density.columns) == ["error_mps", "st_beamsnet", "ma"]
    for m in ("st_beamsnet", "ma"):
        area = np.sum(np.diff(density["error_mps"]) * (density[m].to_numpy()[1:] + density[m].to_numpy()[:-1]) / 2)
        assert area == pytest.approx(1.0, abs=0.02)
    speed = pd.read_csv(paths.plots / "speed.csv")
    np.testing.assert_allclose(speed["truth"], s_true, atol=1e-6)
    assert list(speed.columns) == [
        "sample",
        "mission",
        "t_s",
        "truth",
        "st_beamsnet",
        "st_beamsnet_ens",
        "ma",
        "last",
        "zeta",
        "oracle",
    ]


def test_comparison_json_holds_the_improvements_over_ma(report):
    _, paths, metrics, _ = report
    comparison = json.loads(paths.comparison.read_text())
    o = metrics["overall"]
    assert set(comparison["improvement_over_ma_pct"]) == {"st_beamsnet", "st_beamsnet_ens", "last", "zeta", "oracle"}
    assert comparison["improvement_over_ma_pct"]["st_beamsnet"]["rmse"] == pytest.approx(
        100 * (o["ma"]["rmse"] - o["st_beamsnet"]["rmse"]) / o["ma"]["rmse"]
    )
    assert comparison["improvement_over_ma_pct"]["last"]["vaf"] == pytest.approx(
        100 * (o["last"]["vaf"] - o["ma"]["vaf"]) / o["ma"]["vaf"]
    )


def test_one_trace_per_test_mission_with_the_truth_at_every_epoch(report):
    root, paths, _, md = report
    assert sorted(p.name for p in paths.traces.iterdir()) == [f"{f}.png" for f in FOLDS]
    for f in FOLDS:
        assert f"](figures/traces/{f}.png)" in md
    truth = read_truth(root / "data/dataset/samples.npz", list(FOLDS))
    assert len(truth["Trajectory2"]) == 56
    assert truth["Trajectory2"]["speed"].iloc[0] == pytest.approx(
        np.hypot(1.5 + 0.2 * np.sin(1 / 9), 0.1 * np.cos(1 / 5)), abs=1e-3
    )
    assert read_truth(root / "missing.npz", list(FOLDS)) is None


def test_html_stands_alone_and_shows_the_same_tables(report):
    _, paths, metrics, md = report
    page = paths.html.read_text()
    assert page.count('src="data:image/png;base64,') == md.count("![")
    assert 'src="figures' not in page and "href=" not in page
    assert f'<td class="num"><strong>{metrics["overall"]["st_beamsnet_ens"]["rmse"]:.4f}</strong></td>' in page
    assert "<td>Trajectory1</td>" in page


def test_same_inputs_give_the_same_bytes(report, tmp_path):
    root, paths, _, _ = report
    outputs = [
        paths.markdown,
        paths.html,
        paths.comparison,
        paths.density_figure,
        *sorted(paths.traces.iterdir()),
        *sorted(paths.plots.iterdir()),
    ]
    before = [p.read_bytes() for p in outputs]
    run_report(root)
    assert [p.read_bytes() for p in outputs] == before


def test_sections_say_what_is_missing_without_tuning_or_calibration(report):
    _, _, _, md = report
    assert "No tuning outputs (`reports/tuning/summary.json`)" in md
    assert "No calibration table" in md
    assert md_tables(md)["Data"][0][-1] == {
        "mission": "all",
        "DVL epochs": "114",
        "masked DVL epochs": "0",
        "duration [s]": "112.0",
        "samples": "112",
        "outage epochs": "28",
        "mean speed [m/s]": "",
    }
    assert "No DVL epoch was invalid (NaN, sentinel, zero or jump): nothing was masked." in md


def test_data_section_counts_the_masked_dvl_epochs_per_mission(tmp_path):
    root = make_inputs(tmp_path)
    summary = json.loads((root / "data/dataset/summary.json").read_text())
    summary["missions"][1].update(
        invalid_epochs=20,
        invalid_by_check={"nan": 0, "sentinel": 18, "zero": 0, "jump": 2},
        dropped_samples=23,
        dropped_outage_epochs=6,
    )
    write_json(root / "data/dataset/summary.json", summary)
    paths, _ = run_report(root)
    data = md_tables(paths.markdown.read_text())["Data"]
    assert [row["masked DVL epochs"] for row in data[0]] == ["0", "20", "20"]
    assert data[1] == [
        {
            "mission": "Trajectory2",
            "masked DVL epochs": "20",
            "by check": "sentinel 18, jump 2",
            "dropped windows": "23",
            "dropped outage epochs": "6",
        }
    ]


def test_the_opening_quotes_the_mean_over_missions_and_says_these_folds_shaped_the_configuration(report):
    _, _, metrics, md = report
    a = metrics["verdict"]["overall"]["st_beamsnet"]["across_missions"]
    low, high = a["t_ci"]
    opening = md.splitlines()[2:5]
    assert "the folds that shaped the configuration" in opening[0] and "make holdout" in opening[0]
    bold = next(line for line in opening if line.startswith("**On the mean test mission"))
    assert bold.startswith(
        f"**On the mean test mission ST-BeamsNet is {a['mean_pct']:.1f} % better than MA (95 % t-interval over the "
        f"2 missions {low:.1f} .. {high:.1f}); pooled, RMSE"
    )


def test_headline_names_the_missions_that_are_no_test_fold(report, tmp_path):
    assert report[3].splitlines()[2].startswith("2 leave-one-mission-out folds, 28 outage epochs scored")
    root = make_inputs(tmp_path)
    summary = json.loads((root / "data/dataset/summary.json").read_text())
    summary["missions"].append({**summary["missions"][0], "mission": "Trajectory3"})  # trains and validates only
    write_json(root / "data/dataset/summary.json", summary)
    paths, _ = run_report(root)
    opening = paths.markdown.read_text().splitlines()[2]
    assert opening.startswith("2 leave-one-mission-out folds (Trajectory3: training and validation only), 28 outage")


def test_tuning_and_calibration_sections_when_their_outputs_exist(tmp_path):
    root = make_inputs(tmp_path)
    write_tuning(root)
    write_json(
        root / "reports/calibration.json",
        {
            "real_dir": "../shared/data/snapir-akit",
            "sim_dir": "data/raw",
            "inside": 1,
            "n_stats": 1,
            "stats": {
                "speed_mps": {
                    "real_min": 1.0,
                    "real_median": 1.2,
                    "real_max": 1.5,
                    "sim_min": 1.1,
                    "sim_median": 1.3,
                    "sim_max": 1.4,
                    "inside": True,
                    "parameter": "simulate.speed",
                }
            },
        },
    )
    paths, _ = run_report(root)
    md = paths.markdown.read_text()
    tables = md_tables(md)["Hyper-parameter tuning"]
    best = {r["parameter"]: r for r in tables[0]}
    assert best["alpha"] == {"parameter": "alpha", "Table 1 (paper)": "2", "configured": "2", "best trial": "3"}
    assert best["D"]["configured"] == "16" and best["D"]["best trial"] == "64" and best["D"]["Table 1 (paper)"] == "128"
    assert best["lr"]["best trial"] == "0.001234"
    assert [r["RMSE [m/s]"] for r in tables[1]] == ["0.0410", "0.0520", "0.0610"]
    assert "5 trials requested; run 5, complete 3, pruned 2, failed 0" in md
    assert [r["trial"] for r in tables[3]] == ["3", "2", "0"]  # complete trials, best first
    assert "`python -m pipeline.train model.alpha=3 model.D=64 train.lr=0.0012345`" in md
    assert "](figures/tuning_importance.png)" in md
    calibration = md_tables(md)["Simulated against real logs"][0]
    assert calibration[0]["real"] == "1 .. 1.2 .. 1.5" and calibration[0]["inside"] == "yes"


def test_missing_inputs_are_named(tmp_path):
    root = make_inputs(tmp_path)
    (root / "reports/predictions/Trajectory2.csv").unlink()
    with pytest.raises(InputError, match="Trajectory2.csv: missing; metrics.json has fold Trajectory2"):
        run_report(root)
    with pytest.raises(InputError, match="none.json: missing; run the evaluate stage"):
        read_inputs(tmp_path / "none.json", root, root, root, root, root)


def test_stage_logs_the_report_to_the_parent_run(tmp_path):
    root = make_inputs(tmp_path)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    done = subprocess.run(
        [sys.executable, "-m", "pipeline.report", f"mlflow.tracking_uri={uri}", "hydra.run.dir=outputs/run"],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert (root / "reports/report.md").exists() and (root / "reports/report.html").exists()
    with sqlite3.connect(tmp_path / "mlflow.db") as db:
        (parent,) = db.execute(
            "select run_uuid from tags where key = 'stbeamsnet.role' and value = 'parent'"
        ).fetchall()
        logged = dict(db.execute("select key, value from metrics where run_uuid = ?", parent).fetchall())
        (artifacts,) = db.execute("select artifact_uri from runs where run_uuid = ?", parent).fetchone()
    assert "report.improvement_over_ma_pct.st_beamsnet.rmse" in logged
    folder = Path(artifacts.removeprefix("file://"))
    assert (folder / "report/report.html").exists() and (folder / "report/figures/error_density.png").exists()
    assert sorted(p.name for p in (folder / "report/figures/traces").iterdir()) == [f"{f}.png" for f in FOLDS]


def test_a_figure_interrupted_while_written_leaves_the_old_file_and_no_partial_one(tmp_path):
    import contextlib

    import matplotlib.pyplot as plt

    from stbeamsnet.plots import save

    def killed_midway(target, **kwargs):  # half a PNG written, then the process is interrupted
        opened = open(target, "wb") if isinstance(target, (str, Path)) else contextlib.nullcontext(target)
        with opened as f:
            f.write(b"\x89PNG half")
            raise KeyboardInterrupt

    path = tmp_path / "figure.png"
    path.write_bytes(b"the previous figure")
    fig, ax = plt.subplots()
    fig.savefig = killed_midway
    with pytest.raises(KeyboardInterrupt):
        save(fig, path)
    assert path.read_bytes() == b"the previous figure" and list(tmp_path.iterdir()) == [path]
    fig, ax = plt.subplots()
    ax.plot([0, 1])
    assert save(fig, path).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_how_sure_section_gives_every_method_its_cis_and_p_values_from_metrics_json(report):
    _, paths, metrics, md = report
    verdict = metrics["verdict"]
    pooled, per_fold = md_tables(md)["How sure is this"]
    by_method = {r["method"]: r for r in pooled}
    for name, m in (("ST-BeamsNet", "st_beamsnet"), ("ST-BeamsNet (ensemble)", "st_beamsnet_ens"), ("last", "last")):
        v, row = verdict["overall"][m], by_method[name]
        assert row["RMSE [m/s]"] == f"{v['rmse']:.4f}" == f"{metrics['overall'][m]['rmse']:.4f}"
        low, high = v["vs_ma_ci"]
        assert v["vs_ma_pct"] == pytest.approx(100 * (1 - v["rmse"] / verdict["overall"]["ma"]["rmse"]))
        assert row["vs MA 95 % CI"] == f"{low:.1f} .. {high:.1f}"
        assert row["x oracle"] == f"{v['x_oracle']:.2f}"
    seeds = by_method["ST-BeamsNet"]["RMSE of each seed [m/s]"].split(", ")
    assert len(seeds) == 2 and by_method["ST-BeamsNet (ensemble)"]["RMSE of each seed [m/s]"] == ""
    assert [r["test mission"] for r in per_fold] == list(FOLDS)
    for row in per_fold:
        v = verdict["folds"][row["test mission"]]["st_beamsnet"]
        assert row["ST-BeamsNet vs MA [%]"] == f"{v['vs_ma_pct']:.1f}"
        assert row["ST-BeamsNet DM p"] in (f"{v['dm_p']:.3f}", "< 0.001")
    # The headline quotes the interval of the improvement, not one number alone.
    ens = verdict["overall"]["st_beamsnet_ens"]
    low, high = ens["vs_ma_ci"]
    assert f"better than MA (95 % CI {low:.1f} .. {high:.1f})" in md.split("## ")[0]
    assert paths.improvement_figure.exists() and "](figures/fold_improvement.png)" in md


def test_verdict_judges_every_method_but_ma_across_missions_from_its_per_fold_gains(report):
    _, _, metrics, _ = report
    verdict = metrics["verdict"]
    assert "across_missions" not in verdict["overall"]["ma"]
    assert verdict["settings"]["dm_units"] == "outage epochs, within missions"
    for m in ("st_beamsnet", "st_beamsnet_ens", "last", "oracle"):
        gains = np.array([verdict["folds"][f][m]["vs_ma_pct"] for f in FOLDS])
        a = verdict["overall"][m]["across_missions"]
        assert a == across_missions(gains, SCORING.bootstrap, np.random.default_rng(0))  # exact: rng unused
        assert (a["missions"], a["better"]) == (2, int(np.sum(gains > 0)))
        # the mean of the missions' gains, not the pooled gain, which weighs the missions by their errors
        assert a["mean_pct"] == pytest.approx(gains.mean())
        assert abs(a["mean_pct"] - verdict["overall"][m]["vs_ma_pct"]) > 0.1


def test_headline_quotes_the_across_mission_figures_first_and_labels_the_dm_within_missions(report):
    _, _, metrics, md = report
    a = metrics["verdict"]["overall"]["st_beamsnet"]["across_missions"]
    low, high = a["t_ci"]
    line = next(line for line in md.split("## ")[0].splitlines() if line.startswith("**ST-BeamsNet:"))
    across = (
        f"{a['mean_pct']:.1f} % better than MA on average over 2 test missions (95 % t-interval {low:.1f} .. "
        f"{high:.1f}, sign-flip p {a['sign_flip_p']:.3f}), better than MA on {a['better']} of 2 missions."
    )
    assert line.index(across) < line.index("RMSE") < line.index("Diebold-Mariano p within missions")
    pooled = {r["method"]: r for r in md_tables(md)["How sure is this"][0]}
    row = pooled["ST-BeamsNet"]
    assert row["vs MA across missions 95 % t-interval"] == f"{low:.1f} .. {high:.1f}"
    assert row["sign-flip p across missions"] == "0.500" and pooled["MA"]["sign-flip p across missions"] == ""
    assert "DM p within missions" in row


def test_a_metrics_json_without_across_mission_figures_keeps_the_pooled_lines(report):
    _, _, metrics, _ = report
    old = copy.deepcopy(metrics)
    for v in old["verdict"]["overall"].values():
        v.pop("across_missions", None)
    line = verdict_report.headline(old)[0].text
    v = old["verdict"]["overall"]["st_beamsnet"]
    assert line.startswith(f"**ST-BeamsNet: RMSE {v['rmse']:.4f} m/s") and "t-interval" not in line
    assert "Diebold-Mariano p within missions" in line
    pooled = next(b for b in verdict_report.section(old, None) if b.kind == "table")
    row = dict(zip(pooled.header, pooled.rows[0]))
    assert row["method"] == "ST-BeamsNet" and row["vs MA across missions 95 % t-interval"] == ""
    assert row["RMSE [m/s]"] == f"{v['rmse']:.4f}"
