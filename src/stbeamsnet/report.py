"""The report: Table 2 against the moving average, the noise floor, the leave-one-mission-out folds,
Fig. 4, traces, the error against the outage horizon and what it costs in distance, the tuning summary,
the data and the provenance, as Markdown and as one self-contained HTML page.

It reads stage outputs only and never retrains. Every number of the results comes from
metrics.json, horizon.json or the prediction files. The report is a list of blocks rendered twice from the same
cells, so the Markdown and the HTML agree; nothing in it depends on the clock, so the same inputs
give the same bytes.
"""
from __future__ import annotations

import base64
import html
import importlib.metadata
import math
import os
import platform
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from stbeamsnet.config import simulated_missions
from stbeamsnet.io import atomic_dir, atomic_file, read_json, write_json
from stbeamsnet.metrics import speed_errors
from stbeamsnet.plots import AXES, curves_figure, density_grid, error_density_figure, kde, speed, trace_figure

MODEL, REFERENCE, ORACLE = "st_beamsnet", "ma", "oracle"
LABELS = {MODEL: "ST-BeamsNet", REFERENCE: "MA", ORACLE: "oracle"}

# (key, label, decimals, higher is better): the rows of the paper's Table 2.
METRICS = (("rmse", "RMSE [m/s]", 4, False), ("rmse_pct", "RMSE [%]", 3, False),
           ("mae", "MAE [m/s]", 4, False), ("mae_pct", "MAE [%]", 3, False),
           ("r2", "R^2", 4, True), ("vaf", "VAF [%]", 3, True))
AXIS_DECIMALS = 4
GAIN_DECIMALS = 1            # improvement over MA [%]
RATIO_DECIMALS = 2           # RMSE as a multiple of the oracle's
DISTANCE_DECIMALS = 2        # distance and position errors [m]
COST_LENGTHS_S = (1, 2, 5, 10, 15, 20, 30)  # outage lengths of the cost table (and the longest evaluated)
ERROR_DECIMALS = (4, 5)      # speed-error mean [m/s], variance [(m/s)^2]

# The paper's published values (SPEC.md): Table 1, Table 2 (test mission of mean speed 1.14 m/s), Fig. 4.
PAPER_TABLE1 = {"alpha": 2, "beta": 1, "gamma": 1, "D": 128, "h": 8, "ffe": 256, "b": 2, "k": 3}
PAPER_TABLE2 = {MODEL: {"rmse": 0.098, "rmse_pct": 8.574, "mae": 0.064, "mae_pct": 5.649, "r2": 0.978, "vaf": 97.997},
                REFERENCE: {"rmse": 0.134, "rmse_pct": 11.714, "mae": 0.096, "mae_pct": 8.395, "r2": 0.968,
                            "vaf": 96.971}}
PAPER_FIG4 = {MODEL: {"mean": 0.022, "var": 0.008}, REFERENCE: {"mean": 0.028, "var": 0.013}}
PAPER_MEAN_SPEED_MPS = 1.14
PACKAGES = ("numpy", "pandas", "torch", "lightning", "optuna", "mlflow", "dvc", "hydra-core", "matplotlib")


@dataclass(frozen=True)
class ReportPaths:
    markdown: Path
    html: Path
    comparison: Path         # headline numbers for `dvc metrics show`
    plots: Path              # CSVs for `dvc plots show`
    figures: Path            # error_density.png, horizon figures, traces/<mission>.png; the tune stage's beside them

    @classmethod
    def under(cls, reports: Path, figures: Path) -> "ReportPaths":
        """Return the stage's fixed paths."""
        reports = Path(reports)
        return cls(reports / "report.md", reports / "report.html", reports / "comparison.json", reports / "plots",
                   Path(figures))

    @property
    def density_figure(self) -> Path:
        """Return the path of the Fig. 4 density figure."""
        return self.figures / "error_density.png"

    @property
    def traces(self) -> Path:
        """Return the folder of the per-mission trace figures."""
        return self.figures / "traces"

    @property
    def horizon_figure(self) -> Path:
        """Return the path of the RMSE-against-horizon figure."""
        return self.figures / "horizon_rmse.png"

    @property
    def distance_figure(self) -> Path:
        """Return the path of the distance-error-against-outage-length figure."""
        return self.figures / "outage_distance.png"


@dataclass(frozen=True)
class Inputs:
    metrics: dict                          # metrics.json
    predictions: dict[str, pd.DataFrame]   # fold (its test mission) -> predictions table
    horizon: dict | None = None            # reports/horizon.json
    dataset: dict | None = None            # data/dataset/summary.json
    truth: dict[str, pd.DataFrame] | None = None   # mission -> t_s, speed at every epoch (the trace figures)
    tuning: dict | None = None             # reports/tuning/summary.json
    best_params: dict | None = None        # reports/tuning/best_params.yaml
    trials: pd.DataFrame | None = None     # reports/tuning/trials.csv
    tuning_figures: tuple[Path, ...] = ()  # the tune stage's figures, embedded when present
    calibration: dict | None = None        # reports/calibration.json
    params: dict | None = None             # the configuration (params.yaml)
    provenance: dict | None = None         # name -> value


# --- reading ---------------------------------------------------------------------------------------

def _optional_json(path: Path) -> dict | None:
    """Return the JSON content of `path`, or None when it does not exist."""
    return read_json(path) if Path(path).exists() else None


def read_truth(samples_path: Path, missions: list[str]) -> dict[str, pd.DataFrame] | None:
    """Return mission -> (t_s, clean speed) at every epoch of samples.npz, or None when it is missing."""
    if not Path(samples_path).exists():
        return None
    with np.load(samples_path, allow_pickle=False) as f:
        # Only these members are read; the IMU windows stay on disk.
        mission, t_s, target = f["mission"], f["t_s"], f["target"].astype(np.float64)
    return {m: pd.DataFrame({"t_s": t_s[mission == m], "speed": np.linalg.norm(target[mission == m], axis=1)})
            for m in missions if (mission == m).any()}


def read_inputs(metrics_path: Path, predictions_dir: Path, dataset_dir: Path, tuning_dir: Path, figures_dir: Path,
                calibration_path: Path, params: dict | None = None, provenance: dict | None = None,
                horizon_path: Path | None = None) -> Inputs:
    """Return the report's inputs; the horizon, dataset, tuning and calibration files may be missing."""
    metrics_path = Path(metrics_path)
    if not metrics_path.exists():
        raise FileNotFoundError(f"{metrics_path}: missing; run the evaluate stage first (dvc repro evaluate)")
    metrics = read_json(metrics_path)
    predictions = {}
    for fold in metrics["folds"]:
        path = Path(predictions_dir) / f"{fold}.csv"
        if not path.exists():
            raise FileNotFoundError(f"{path}: missing; metrics.json has fold {fold} (dvc repro train@{fold})")
        predictions[fold] = pd.read_csv(path)
    tuning_dir, figures_dir = Path(tuning_dir), Path(figures_dir)
    best = tuning_dir / "best_params.yaml"
    trials = tuning_dir / "trials.csv"
    figures = tuple(p for p in (figures_dir / "tuning_importance.png", figures_dir / "tuning_history.png") if p.exists())
    return Inputs(metrics=metrics, predictions=predictions,
                  horizon=_optional_json(Path(horizon_path)) if horizon_path is not None else None,
                  dataset=_optional_json(Path(dataset_dir) / "summary.json"),
                  truth=read_truth(Path(dataset_dir) / "samples.npz", list(metrics["folds"])),
                  tuning=_optional_json(tuning_dir / "summary.json"),
                  best_params=yaml.safe_load(best.read_text()) if best.exists() else None,
                  trials=pd.read_csv(trials) if trials.exists() else None, tuning_figures=figures,
                  calibration=_optional_json(Path(calibration_path)), params=params, provenance=provenance)


def provenance(params: dict, commit: str) -> dict[str, str]:
    """Return what produced the report: commit, seed, profile, package versions and this machine."""
    out = {"git commit": commit, "profile": str(params.get("profile_name")), "seed": str(params.get("seed")),
           "data.raw_dir": str(params.get("data", {}).get("raw_dir"))}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    out["python"] = platform.python_version()
    out["machine"] = f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs, {_cpu_model()}"
    return out


def _cpu_model() -> str:
    """Return the CPU's model name."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


# --- numbers ----------------------------------------------------------------------------------------

def fmt(value, decimals: int) -> str:
    """Return `value` with `decimals` decimals, or 'n/a' when it is missing or not finite."""
    if value is None or not math.isfinite(float(value)):
        return "n/a"
    return f"{float(value):.{decimals}f}"


def methods(metrics: dict) -> list[str]:
    """Return the methods of metrics.json: ST-BeamsNet first, MA second, the others in file order."""
    names = list(metrics["overall"])
    return [m for m in (MODEL, REFERENCE) if m in names] + [m for m in names if m not in (MODEL, REFERENCE)]


def label(method: str) -> str:
    """Return a method's display name."""
    return LABELS.get(method, method)


def gain(value: float, reference: float, higher_is_better: bool) -> float:
    """Return the improvement over the reference in %: positive is better, for errors and scores alike."""
    if not (math.isfinite(value) and math.isfinite(reference)) or reference == 0:
        return float("nan")
    return 100 * ((value - reference) if higher_is_better else (reference - value)) / abs(reference)


def improvements(metrics: dict) -> dict[str, dict[str, float]]:
    """Return {method: {metric: improvement over MA [%]}} of the pooled metrics, MA itself excluded."""
    overall = metrics["overall"]
    if REFERENCE not in overall:
        return {}
    ref = overall[REFERENCE]
    return {m: {key: gain(overall[m][key], ref[key], higher) for key, _, _, higher in METRICS}
            for m in methods(metrics) if m != REFERENCE}


def pooled(predictions: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Return the prediction tables of every fold, one after the other in fold order."""
    return pd.concat(list(predictions.values()), ignore_index=True)


def pooled_errors(predictions: dict[str, pd.DataFrame], names: list[str]) -> dict[str, np.ndarray]:
    """Return {method: speed errors |v_pred| - |v_true|} over the outage epochs of every fold, in fold order."""
    table_ = pooled(predictions)
    v_true = table_[[f"{a}_true" for a in AXES]].to_numpy()
    return {m: speed_errors(v_true, table_[[f"{m}_{a}" for a in AXES]].to_numpy()) for m in names}


def error_stats(predictions: dict[str, pd.DataFrame], names: list[str]) -> dict[str, dict[str, float]]:
    """Return {method: {mean_mps, var_mps2}} of the pooled speed errors (population variance)."""
    return {m: {"mean_mps": float(np.mean(e)), "var_mps2": float(np.var(e))}
            for m, e in pooled_errors(predictions, names).items()}


def over_oracle(metrics: dict) -> dict[str, float]:
    """Return {method: pooled RMSE / the oracle's} (1 would leave nothing to gain), the oracle excluded."""
    overall = metrics["overall"]
    if ORACLE not in overall:
        return {}
    floor = overall[ORACLE]["rmse"]
    return {m: overall[m]["rmse"] / floor if floor > 0 else float("nan") for m in methods(metrics) if m != ORACLE}


def at_lengths(horizon: dict) -> list[int]:
    """Return the indices of horizon.json's steps shown in the cost table: COST_LENGTHS_S and the longest."""
    steps = horizon["steps"]
    wanted = set(COST_LENGTHS_S) | ({steps[-1]} if steps else set())
    return [i for i, s in enumerate(steps) if s in wanted]


def comparison(metrics: dict, predictions: dict[str, pd.DataFrame], horizon: dict | None = None) -> dict:
    """Return the report's headline numbers (for `dvc metrics show`): improvement over MA, RMSE over the
    oracle's, speed-error stats and, with horizon.json, the errors at the end of the longest outage."""
    out = {"improvement_over_ma_pct": improvements(metrics), "rmse_over_oracle": over_oracle(metrics),
           "speed_error": error_stats(predictions, methods(metrics))}
    if horizon and horizon["steps"]:
        out["longest_outage"] = {"length_s": horizon["steps"][-1],
                                 **{m: {k: v[-1] for k, v in c.items()} for m, c in horizon["methods"].items()}}
    return out


# --- blocks: the report's content, rendered to Markdown and HTML ---------------------------------------

@dataclass(frozen=True)
class Block:
    kind: str                 # heading, text, table, image, code
    text: str = ""            # heading and text: inline Markdown (`code`, **bold**); image: its caption
    level: int = 2            # heading level
    header: tuple = ()        # table
    rows: tuple = ()          # table: tuples of cell strings
    path: Path | None = None  # image


def heading(text: str, level: int = 2) -> Block:
    """Return a heading block."""
    return Block("heading", text, level=level)


def text(line: str) -> Block:
    """Return a paragraph block (inline Markdown)."""
    return Block("text", line)


def table(header: list[str], rows: list[list[str]]) -> Block:
    """Return a table block of cell strings."""
    return Block("table", header=tuple(header), rows=tuple(tuple(r) for r in rows))


def image(path: Path, caption: str) -> Block:
    """Return an image block: a link in Markdown, embedded in HTML."""
    return Block("image", caption, path=Path(path))


def _best(cells: list[str], higher_is_better: bool, names: list[str] | None = None) -> list[str]:
    """Return the cells with the best value in bold (several when tied at the printed precision).

    With `names` (each cell's method), the oracle's cell competes with none: it is the floor, not a method.
    """
    competes = [m != ORACLE for m in names] if names is not None else [True] * len(cells)
    values = [float(c) if c != "n/a" and ok else math.nan for c, ok in zip(cells, competes)]
    finite = [v for v in values if math.isfinite(v)]
    if len(finite) < 2:
        return cells
    best = max(finite) if higher_is_better else min(finite)
    return [f"**{c}**" if v == best else c for c, v in zip(cells, values)]


def table2(metrics: dict) -> list[Block]:
    """Return the Table 2 section: pooled metrics of every method, improvement over MA, the paper's values."""
    names = methods(metrics)
    overall = metrics["overall"]
    others = [m for m in names if m != REFERENCE] if REFERENCE in names else []
    gains = improvements(metrics)
    header = (["metric"] + [label(m) for m in names] + [f"{label(m)} vs MA [%]" for m in others]
              + [f"paper {label(MODEL)}", f"paper {label(REFERENCE)}", f"paper {label(MODEL)} vs MA [%]"])
    rows = []
    for key, name, d, higher in METRICS:
        paper = [PAPER_TABLE2[MODEL][key], PAPER_TABLE2[REFERENCE][key]]
        paper_gain = gain(paper[0], paper[1], higher)
        rows.append([name] + _best([fmt(overall[m][key], d) for m in names], higher, names)
                    + [fmt(gains[m][key], GAIN_DECIMALS) for m in others]
                    + [f"{p:.3f}" for p in paper] + [fmt(paper_gain, GAIN_DECIMALS)])
    for axis in "xyz":
        ref = overall[REFERENCE]["vec_rmse"][axis] if REFERENCE in names else math.nan
        rows.append([f"RMSE v_{axis} [m/s]"]
                    + _best([fmt(overall[m]["vec_rmse"][axis], AXIS_DECIMALS) for m in names], False, names)
                    + [fmt(gain(overall[m]["vec_rmse"][axis], ref, False), GAIN_DECIMALS) for m in others]
                    + ["-", "-", "-"])
    return [heading("Comparison with the moving average (Table 2)"),
            text("Speed metrics over the outage epochs of every test mission together (leave-one-mission-out), "
                 "best method in bold (the oracle, a noise floor, is not a competitor). MA is the mean of the n "
                 "past DVL vectors. \"vs MA\" is the improvement "
                 "over MA in %: the relative reduction of an error, the relative increase of R^2 and VAF. "
                 "The paper's columns are its published Table 2 (one test mission, mean speed "
                 f"{PAPER_MEAN_SPEED_MPS} m/s). The per-axis rows are the RMSE of each body-frame component."),
            table(header, rows)]


def headline(metrics: dict, predictions: dict[str, pd.DataFrame]) -> list[Block]:
    """Return the opening lines: how much ST-BeamsNet beats MA on RMSE, here and in the paper."""
    table_ = pooled(predictions)
    lines = [f"{len(predictions)} leave-one-mission-out folds, {len(table_)} outage epochs scored, "
             f"mean true speed at them {fmt(float(np.mean(speed(table_, 'true'))), 3)} m/s "
             f"(the paper's test mission: {PAPER_MEAN_SPEED_MPS} m/s)."]
    overall = metrics["overall"]
    if MODEL in overall and REFERENCE in overall:
        g = gain(overall[MODEL]["rmse"], overall[REFERENCE]["rmse"], False)
        paper = gain(PAPER_TABLE2[MODEL]["rmse"], PAPER_TABLE2[REFERENCE]["rmse"], False)
        verdict = "better" if g >= 0 else "worse"
        lines.append(f"**{label(MODEL)} RMSE {fmt(overall[MODEL]['rmse'], 4)} m/s against "
                     f"{fmt(overall[REFERENCE]['rmse'], 4)} m/s for MA: {fmt(abs(g), GAIN_DECIMALS)} % {verdict}** "
                     f"(paper: {fmt(paper, GAIN_DECIMALS)} % better).")
    ratios = over_oracle(metrics)
    if ratios:
        shown = [m for m in (MODEL, REFERENCE) if m in ratios]
        lines.append(f"Noise floor (oracle): RMSE {fmt(overall[ORACLE]['rmse'], 4)} m/s; "
                     + ", ".join(f"{label(m)} is {fmt(ratios[m], RATIO_DECIMALS)} x it" for m in shown) + ".")
    return [text(line) for line in lines]


def noise_floor_section(metrics: dict) -> list[Block]:
    """Return the noise-floor section: each method's RMSE, its margin over MA and its multiple of the oracle's."""
    overall = metrics["overall"]
    if ORACLE not in overall:
        return []
    ratios, gains, floor = over_oracle(metrics), improvements(metrics), overall[ORACLE]["rmse"]
    rows = []
    for m in methods(metrics):
        margin = gains.get(m, {}).get("rmse", 0.0 if m == REFERENCE else math.nan)
        rows.append([label(m), fmt(overall[m]["rmse"], 4), fmt(margin, GAIN_DECIMALS),
                     fmt(ratios.get(m, 1.0), RATIO_DECIMALS), fmt(overall[m]["rmse"] - floor, 4)])
    return [heading("Noise floor: how much is left to gain"),
            text("The oracle knows the true velocity change from each of the n measured epochs before an outage "
                 "to the missing one, moves each noisy past vector by it and averages them: its error is the DVL "
                 "measurement noise alone, a floor that no forecaster from the same inputs beats by much. "
                 "\"x oracle\" is a method's RMSE as a multiple of the oracle's (1.00 would leave nothing to gain); "
                 "\"above the floor\" is the RMSE minus the oracle's."),
            table(["method", "RMSE [m/s]", "vs MA [%]", "x oracle", "above the floor [m/s]"], rows)]


def horizon_section(horizon: dict | None, names: list[str], figure: Path | None) -> list[Block]:
    """Return the long-outage section: each method's speed RMSE at every step of the outage, and its figure."""
    blocks = [heading("Longer outages: error against the outage horizon")]
    if horizon is None:
        return blocks + [text("No long-outage evaluation (`reports/horizon.json`); the train and evaluate stages "
                              "write it (`dvc repro evaluate`).")]
    shown = [m for m in names if m in horizon["methods"]] + [m for m in horizon["methods"] if m not in names]
    steps = horizon["steps"]
    blocks.append(text(
        f"{horizon['outages']} complete outages of {steps[-1] if steps else 0} DVL epochs on the test missions, one "
        "starting after every n measured epochs. Through an outage the IMU keeps arriving; each method forecasts "
        "every missing epoch from that interval's IMU window and its n last vectors, its own forecasts once the "
        "measured ones run out. The oracle moves the n vectors measured before the outage by the true velocity "
        "change. Speed RMSE at each step over all outages, the best method (oracle aside) in bold."))
    rows = []
    for i, s in enumerate(steps):
        rows.append([str(s), fmt(horizon["elapsed_s"][i], 2)]
                    + _best([fmt(horizon["methods"][m]["rmse"][i], 4) for m in shown], False, shown))
    blocks.append(table(["step", "time since the last DVL [s]"] + [f"{label(m)} RMSE [m/s]" for m in shown], rows))
    if figure is not None:
        blocks.append(image(figure, "Speed RMSE against the time since the last DVL measurement, per method."))
    return blocks


def cost_section(horizon: dict | None, names: list[str], figure: Path | None) -> list[Block]:
    """Return what the error costs: the distance error (and navigation-frame position error) at an outage's end."""
    blocks = [heading("What the error costs: distance through an outage")]
    if horizon is None or not horizon["steps"]:
        return blocks + [text("No long-outage evaluation (`reports/horizon.json`).")]
    shown = [m for m in names if m in horizon["methods"]] + [m for m in horizon["methods"] if m not in names]
    nav = bool(horizon.get("nav_frame"))
    blocks.append(text(
        "Each method's forecast speed integrated over an outage, minus the true distance travelled: the "
        "along-track distance error at the outage's end, RMS over the outages, for each outage length. "
        + ("On these simulated missions the GT attitude is exact, so the body-frame forecasts are also rotated "
           "into the navigation frame with it and integrated: the horizontal position error at the outage's end."
           if nav else "The missions are not the simulated ones (`data.raw_dir` is not `paths.simulated`): the GT "
           "attitude is not exact, so no navigation-frame position error is given.")))
    header = ["outage length [s]"] + [f"{label(m)} distance [m]" for m in shown]
    header += [f"{label(m)} position [m]" for m in shown] if nav else []
    rows = []
    for i in at_lengths(horizon):
        row = [str(horizon["steps"][i])]
        row += _best([fmt(horizon["methods"][m]["distance_rms_m"][i], DISTANCE_DECIMALS) for m in shown], False, shown)
        if nav:
            row += _best([fmt(horizon["methods"][m]["position_rms_m"][i], DISTANCE_DECIMALS) for m in shown], False,
                         shown)
        rows.append(row)
    blocks.append(table(header, rows))
    if figure is not None:
        blocks.append(image(figure, "RMS along-track distance error" + (" and horizontal position error" if nav else "")
                            + " at the end of an outage, against its length, per method."))
    return blocks


def folds_table(metrics: dict, predictions: dict[str, pd.DataFrame]) -> list[Block]:
    """Return the leave-one-mission-out section: each fold's RMSE per method, mean and std over folds."""
    names = methods(metrics)
    with_gain = MODEL in names and REFERENCE in names
    header = ["test mission", "outage epochs"] + [f"{label(m)} RMSE [m/s]" for m in names]
    header += [f"{label(MODEL)} vs MA [%]"] if with_gain else []
    rows, fold_gains = [], []
    for fold, values in metrics["folds"].items():
        row = [fold, str(len(predictions[fold]))] + _best([fmt(values[m]["rmse"], 4) for m in names], False, names)
        if with_gain:
            fold_gains.append(gain(values[MODEL]["rmse"], values[REFERENCE]["rmse"], False))
            row.append(fmt(fold_gains[-1], GAIN_DECIMALS))
        rows.append(row)
    overall = metrics["overall"]
    for name, key, stat in (("mean over folds", "fold_mean", np.mean), ("std over folds", "fold_std", np.std)):
        row = [name, ""] + [fmt(overall[m][key]["rmse"], 4) for m in names]
        rows.append(row + ([fmt(float(stat(fold_gains)), GAIN_DECIMALS)] if with_gain else []))
    row = ["all outage epochs", str(sum(len(t) for t in predictions.values()))]
    row += [fmt(overall[m]["rmse"], 4) for m in names]
    if with_gain:
        row.append(fmt(gain(overall[MODEL]["rmse"], overall[REFERENCE]["rmse"], False), GAIN_DECIMALS))
    rows.append(row)
    return [heading("Leave-one-mission-out folds"),
            text("Fold i trains on the other missions and is scored on the outage epochs of mission i. "
                 "The std is the population std (ddof 0) over folds; the last row pools every fold's epochs "
                 "(Table 2). The improvement rows are the mean and std of the per-fold improvements."),
            table(header, rows)]


def density_section(stats: dict, shown: list[str], figure: Path | None) -> list[Block]:
    """Return the Fig. 4 section: each method's speed-error mean and variance, the paper's, the density figure."""
    md, vd = ERROR_DECIMALS
    rows = []
    for m, s in stats.items():
        paper = PAPER_FIG4.get(m)
        rows.append([label(m), fmt(s["mean_mps"], md), fmt(s["var_mps2"], vd),
                     f"{paper['mean']:.3f}" if paper else "-", f"{paper['var']:.3f}" if paper else "-"])
    blocks = [heading("Speed error density (Fig. 4)"),
              text("Speed error |v_forecast| - |v_true| at the outage epochs of every test mission together."),
              table(["method", "mean [m/s]", "variance [(m/s)^2]", "paper mean [m/s]", "paper variance"], rows)]
    if figure is not None:
        blocks.append(image(figure, "Probability density of the speed errors of "
                            + " and ".join(label(m) for m in shown) + " (lines: Gaussian kernel density; "
                            "shading: histogram), mean and variance in the legend."))
    return blocks


def density_legend(stats: dict, shown: list[str]) -> dict[str, str]:
    """Return the figure's legend text of each shown method, at the report's precision."""
    md, vd = ERROR_DECIMALS
    return {m: f"{label(m)}: mean {fmt(stats[m]['mean_mps'], md)}, var {fmt(stats[m]['var_mps2'], vd)}"
            for m in shown}


def trace_section(figures: dict[str, Path]) -> list[Block]:
    """Return the forecast-vs-truth figures, one per test mission."""
    blocks = [heading("Forecasts of each test mission"),
              text("Top: the clean speed (line) and each method's forecast at the outage epochs (dots). "
                   "Bottom: the forecast speed minus the true speed. Ticks on the time axis mark the outage epochs.")]
    return blocks + [image(path, f"Test mission {fold}.") for fold, path in figures.items()]


def _metric_cells(m: dict) -> list[str]:
    """Return the Table 2 metrics of one metrics dict as cells."""
    return [fmt(m.get(key), d) for key, _, d, _ in METRICS]


def tuning_section(inputs: Inputs) -> list[Block]:
    """Return the tuning summary: best parameters against Table 1, the held-out score, trials, importance."""
    blocks = [heading("Hyper-parameter tuning")]
    summary = inputs.tuning
    if summary is None:
        return blocks + [text("No tuning outputs (`reports/tuning/summary.json`); run the tune stage "
                              "(`dvc repro tune`) for this section.")]
    counts = summary.get("trials", {})
    blocks.append(text(f"Study `{summary.get('study')}` on fold `{summary.get('fold')}`: trials score on the "
                       "fold's validation missions only; its test mission scores the best configuration once. "
                       f"{summary.get('n_trials')} trials requested; run {counts.get('run')}, complete "
                       f"{counts.get('complete')}, pruned {counts.get('pruned')}, failed {counts.get('failed')}."))
    best = summary.get("best", {})
    params = best.get("params", {})
    model = (inputs.params or {}).get("model", {})
    configured_lr = (inputs.params or {}).get("train", {}).get("lr")
    rows = [[k, str(PAPER_TABLE1[k]), str(model.get(k, "-")), str(params.get(k, "-"))] for k in PAPER_TABLE1]
    rows.append(["lr", "-", str(configured_lr if configured_lr is not None else "-"),
                 f"{params['lr']:.4g}" if "lr" in params else "-"])
    blocks += [text(f"Best trial {best.get('trial')}, validation loss {fmt(best.get('val_loss'), 5)}."),
               table(["parameter", "Table 1 (paper)", "configured", "best trial"], rows)]
    if inputs.best_params and inputs.best_params.get("overrides"):
        blocks.append(text(f"To train with it: `python -m pipeline.train {inputs.best_params['overrides']}`"))
    heldout = summary.get("heldout")
    if heldout:
        names = {"tuned": f"{label(MODEL)}, best trial", "configured": f"{label(MODEL)}, configured",
                 "ma": label(REFERENCE)}
        rows = [[names.get(k, k)] + _metric_cells(m) for k, m in heldout.items()]
        blocks += [text(f"Held-out score on test mission `{summary.get('fold')}`:"),
                   table(["model"] + [name for _, name, _, _ in METRICS], rows)]
    importance = summary.get("importance")
    if isinstance(importance, dict) and importance:
        blocks.append(table(["parameter", "importance (fANOVA)"],
                            [[k, fmt(v, 3)] for k, v in importance.items()]))
    elif importance:
        blocks.append(text(str(importance)))
    if inputs.trials is not None and len(inputs.trials):
        done = inputs.trials[inputs.trials["state"] == "COMPLETE"].sort_values(["value", "number"]).head(10)
        keys = [k for k in ("alpha", "beta", "D", "h", "ffe", "b", "k", "lr") if k in done.columns]
        rows = [[str(int(r["number"])), fmt(r["value"], 5)] + [_param(r[k]) for k in keys] for _, r in done.iterrows()]
        if rows:
            blocks += [text("The best complete trials (from `trials.csv`):"),
                       table(["trial", "validation loss"] + keys, rows)]
    names = {"tuning_importance.png": "Hyper-parameter importance.", "tuning_history.png": "Tuning history."}
    return blocks + [image(p, names.get(p.name, p.name)) for p in inputs.tuning_figures]


def _param(value) -> str:
    """Return a hyper-parameter from trials.csv as a cell: integers plain, rates to 4 digits."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.4g}" if isinstance(value, float) and not float(value).is_integer() else str(int(value))


def data_section(inputs: Inputs) -> list[Block]:
    """Return the data summary: missions, durations, samples, noise and outage parameters, calibration."""
    blocks = [heading("Data")]
    summary = inputs.dataset
    if summary is None:
        blocks.append(text("No dataset summary (`data/dataset/summary.json`)."))
    else:
        missions = summary["missions"]
        rows = [[m["mission"], str(m["epochs"]), fmt(m["duration_s"], 1), str(m["samples"]),
                 str(m["outage_epochs"]), fmt(m["mean_speed_mps"], 3)] for m in missions]
        rows.append(["all", str(sum(m["epochs"] for m in missions)), fmt(sum(m["duration_s"] for m in missions), 1),
                     str(summary["n_samples"]), str(summary["n_outage"]), ""])
        blocks.append(table(["mission", "DVL epochs", "duration [s]", "samples", "outage epochs",
                             "mean speed [m/s]"], rows))
        ds, outage = summary.get("dataset", {}), summary.get("outage", {})
        settings = [["IMU samples per DVL interval", str(summary.get("window"))],
                    ["past DVL vectors n", str(ds.get("n_past"))], ["trained on", str(ds.get("train_on"))]]
        settings += [[f"noise: {k}", str(v)] for k, v in ds.get("noise", {}).items()]
        settings += [[f"outage: {k}", str(v)] for k, v in outage.items()]
        settings.append(["seed", str(summary.get("seed"))])
        raw = (inputs.params or {}).get("data", {}).get("raw_dir")
        blocks += [text(f"Missions from `{raw}`." if raw else "Missions:"), table(["setting", "value"], settings)]
    blocks.append(heading("Simulated against real logs", level=3))
    cal = inputs.calibration
    if cal is None:
        return blocks + [text("No calibration table (`reports/calibration.json`); `python -m pipeline.calibrate` "
                              "writes it.")]
    rows = [[f"`{name}`", f"{s['real_min']:.4g} .. {s['real_median']:.4g} .. {s['real_max']:.4g}",
             f"{s['sim_min']:.4g} .. {s['sim_median']:.4g} .. {s['sim_max']:.4g}", "yes" if s["inside"] else "**no**",
             f"`{s['parameter']}`"] for name, s in cal["stats"].items()]
    return blocks + [text(f"Real: `{cal['real_dir']}`. Simulated: `{cal['sim_dir']}`. Min .. median .. max over "
                          f"missions; {cal['inside']} of {cal['n_stats']} simulated medians lie inside the real range."),
                     table(["statistic", "real", "simulated", "inside", "parameter"], rows)]


def provenance_section(values: dict | None) -> list[Block]:
    """Return the provenance table."""
    rows = [[k, f"`{v}`"] for k, v in (values or {}).items()]
    return [heading("Provenance"), table(["", "value"], rows)] if rows else []


def build(inputs: Inputs, density_figure: Path | None, traces: dict[str, Path],
          horizon_figures: dict[str, Path] | None = None) -> list[Block]:
    """Return the report's blocks, in reading order; `horizon_figures` holds "rmse" and "distance"."""
    params = inputs.params or {}
    raw = params.get("data", {}).get("raw_dir")
    about = [f"{params['profile_name']} profile"] if params.get("profile_name") else []
    if raw:   # a reader must see at once whether these are the simulated missions or a vehicle's logs
        simulated = simulated_missions(raw, params.get("paths", {}).get("simulated"))
        about.append("simulated missions" if simulated else f"missions from {raw}")
    title = "ST-BeamsNet: forecasts during complete DVL outages" + (f" ({', '.join(about)})" if about else "")
    names = methods(inputs.metrics)
    stats = error_stats(inputs.predictions, names)
    figures = horizon_figures or {}
    return ([heading(title, level=1)] + headline(inputs.metrics, inputs.predictions) + table2(inputs.metrics)
            + noise_floor_section(inputs.metrics) + folds_table(inputs.metrics, inputs.predictions)
            + density_section(stats, shown_methods(names), density_figure) + trace_section(traces)
            + horizon_section(inputs.horizon, names, figures.get("rmse"))
            + cost_section(inputs.horizon, names, figures.get("distance"))
            + tuning_section(inputs) + data_section(inputs) + provenance_section(inputs.provenance))


def shown_methods(names: list[str]) -> list[str]:
    """Return the methods of the density figure: the paper's two when present, else all."""
    return [m for m in (MODEL, REFERENCE) if m in names] or names


# --- rendering ---------------------------------------------------------------------------------------

def _number(cell: str) -> float | None:
    """Return the number in a cell (bold or code marks ignored), or None."""
    try:
        return float(cell.strip("*`"))
    except ValueError:
        return None


def numeric_columns(b: Block) -> list[bool]:
    """Return, per column of a table, whether it holds numbers (right-aligned) rather than text."""
    columns = list(zip(*b.rows)) if b.rows else [() for _ in b.header]
    return [any(_number(c) is not None for c in col) and all(_number(c) is not None or c in ("", "n/a", "-")
                                                            for c in col) for col in columns]


def to_markdown(blocks: list[Block], base: Path) -> str:
    """Return the blocks as Markdown; images are linked relative to `base` (the report's folder)."""
    out = []
    for b in blocks:
        if b.kind == "heading":
            out.append(f"{'#' * b.level} {b.text}")
        elif b.kind == "text":
            out.append(b.text)
        elif b.kind == "table":
            align = ["---:" if numeric else "---" for numeric in numeric_columns(b)]
            lines = ["| " + " | ".join(b.header) + " |", "|" + "|".join(align) + "|"]
            lines += ["| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in b.rows]
            out.append("\n".join(lines))
        elif b.kind == "image":
            out.append(f"![{b.text}]({os.path.relpath(b.path, base)})\n\n*{b.text}*")
    return "\n\n".join(out) + "\n"


def _inline(text_: str) -> str:
    """Return inline Markdown (`code`, **bold**) as HTML."""
    escaped = html.escape(text_, quote=False)
    escaped = re.sub(r"`([^`]+)`", r"<code>\1</code>", escaped)
    return re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", escaped)


STYLE_CSS = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:0.9em}th,td{border:1px solid #ccc;padding:3px 8px}
th{background:#f3f3f3}td.num{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:1em 0}img{max-width:100%}figcaption{font-size:0.9em;color:#555}code{font-size:0.9em}"""


def to_html(blocks: list[Block]) -> str:
    """Return the blocks as one HTML page with every image embedded (base64), so it stands alone."""
    title = next((b.text for b in blocks if b.kind == "heading"), "report")
    out = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
           f"<title>{html.escape(title)}</title>", f"<style>{STYLE_CSS}</style>", "</head>", "<body>"]
    for b in blocks:
        if b.kind == "heading":
            out.append(f"<h{b.level}>{_inline(b.text)}</h{b.level}>")
        elif b.kind == "text":
            out.append(f"<p>{_inline(b.text)}</p>")
        elif b.kind == "table":
            cls = ['' if not numeric else ' class="num"' for numeric in numeric_columns(b)]
            out.append("<table>")
            out.append("<tr>" + "".join(f"<th>{_inline(c)}</th>" for c in b.header) + "</tr>")
            out += ["<tr>" + "".join(f"<td{k}>{_inline(c)}</td>" for k, c in zip(cls, row)) + "</tr>" for row in b.rows]
            out.append("</table>")
        elif b.kind == "image":
            data = base64.b64encode(Path(b.path).read_bytes()).decode("ascii")
            out.append(f'<figure><img alt="{html.escape(b.text)}" src="data:image/png;base64,{data}">'
                       f"<figcaption>{_inline(b.text)}</figcaption></figure>")
    out += ["</body>", "</html>"]
    return "\n".join(out) + "\n"


# --- the stage ---------------------------------------------------------------------------------------

def write_plot_data(inputs: Inputs, shown: list[str], folder: Path) -> dict[str, Path]:
    """Write the CSVs of `dvc plots show`: the error densities (Fig. 4) and every scored epoch's speeds."""
    folder = Path(folder)
    table_ = pooled(inputs.predictions)
    errors = pooled_errors(inputs.predictions, shown)
    grid = density_grid(errors)
    density = pd.DataFrame({"error_mps": grid, **{m: kde(e, grid) for m, e in errors.items()}})
    speeds = pd.DataFrame({"sample": np.arange(len(table_)), "mission": table_["mission"], "t_s": table_["t_s"],
                           "truth": speed(table_, "true"),
                           **{m: speed(table_, m) for m in methods(inputs.metrics)}})
    frames = {"density": density, "speed": speeds}
    if inputs.horizon is not None:
        h = inputs.horizon
        frames["horizon_rmse"] = pd.DataFrame({"horizon_s": h["steps"], "elapsed_s": h["elapsed_s"],
                                               **{m: c["rmse"] for m, c in h["methods"].items()}})
        distance = {m: c["distance_rms_m"] for m, c in h["methods"].items()}
        distance.update({f"{m}_position": c["position_rms_m"] for m, c in h["methods"].items()
                         if "position_rms_m" in c})
        frames["outage_distance"] = pd.DataFrame({"horizon_s": h["steps"], **distance})
    names = {"density": "error_density.csv", "speed": "speed.csv", "horizon_rmse": "horizon_rmse.csv",
             "outage_distance": "outage_distance.csv"}
    paths = {k: folder / names[k] for k in frames}
    with atomic_dir(folder) as tmp:
        for k, frame in frames.items():
            frame.to_csv(tmp / names[k], index=False, float_format="%.6f")
    return paths


def write_horizon_figures(inputs: Inputs, paths: ReportPaths) -> dict[str, Path]:
    """Write the RMSE-against-horizon and distance-against-length figures; return their paths ({} without them)."""
    h = inputs.horizon
    if h is None or not h["steps"]:
        return {}
    names = methods(inputs.metrics)
    shown = [m for m in names if m in h["methods"]] + [m for m in h["methods"] if m not in names]
    labels = {m: label(m) for m in shown}
    rmse = curves_figure(h["elapsed_s"], [("speed RMSE [m/s]", {m: h["methods"][m]["rmse"] for m in shown})],
                         labels, "time since the last DVL measurement [s]",
                         f"Speed RMSE through {h['outages']} complete outages", paths.horizon_figure, reference=ORACLE)
    panels = [("RMS along-track distance error [m]", {m: h["methods"][m]["distance_rms_m"] for m in shown})]
    if h.get("nav_frame"):
        panels.append(("RMS horizontal position error [m]", {m: h["methods"][m]["position_rms_m"] for m in shown}))
    distance = curves_figure(h["elapsed_s"], panels, labels, "outage length [s]",
                             "Error at the end of an outage, against its length", paths.distance_figure,
                             reference=ORACLE)
    return {"rmse": rmse, "distance": distance}


def write_figures(inputs: Inputs, paths: ReportPaths) -> tuple[Path, dict[str, Path]]:
    """Write the density figure and one trace figure per test mission; return their paths."""
    names = methods(inputs.metrics)
    shown = shown_methods(names)
    stats = error_stats(inputs.predictions, shown)
    density = error_density_figure(pooled_errors(inputs.predictions, shown), density_legend(stats, shown),
                                   paths.density_figure)
    traces = {}
    labels = {m: label(m) for m in names}
    with atomic_dir(paths.traces) as tmp:
        for fold, t in inputs.predictions.items():
            truth = (inputs.truth or {}).get(fold)
            trace_figure(t, fold, tmp / f"{fold}.png", names, labels, truth)
            traces[fold] = paths.traces / f"{fold}.png"
    return density, traces


def write_report(inputs: Inputs, paths: ReportPaths) -> list[Path]:
    """Write report.md, report.html, their figures, the comparison metrics and the plot CSVs; return the paths."""
    density, traces = write_figures(inputs, paths)
    horizon_figures = write_horizon_figures(inputs, paths)
    plots = write_plot_data(inputs, shown_methods(methods(inputs.metrics)), paths.plots)
    write_json(paths.comparison, comparison(inputs.metrics, inputs.predictions, inputs.horizon))
    blocks = build(inputs, density, traces, horizon_figures)
    with atomic_file(paths.markdown) as f:
        f.write(to_markdown(blocks, paths.markdown.parent))
    with atomic_file(paths.html) as f:
        f.write(to_html(blocks))
    return [paths.markdown, paths.html, paths.comparison, density, *traces.values(), *horizon_figures.values(),
            *plots.values()]
