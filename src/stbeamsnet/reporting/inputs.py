"""The report's inputs: the stage outputs it reads (never retraining), its output paths and its provenance."""

from __future__ import annotations

import importlib.metadata
import os
import platform
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from stbeamsnet.errors import InputError
from stbeamsnet.io import read_json

PACKAGES = ("numpy", "pandas", "torch", "lightning", "optuna", "mlflow", "dvc", "hydra-core", "matplotlib")


@dataclass(frozen=True)
class ReportPaths:
    markdown: Path
    html: Path
    comparison: Path  # headline numbers for `dvc metrics show`
    plots: Path  # CSVs for `dvc plots show`
    figures: Path  # error_density.png, horizon figures, traces/<mission>.png; the tune stage's beside them

    @classmethod
    def under(cls, reports: Path, figures: Path) -> ReportPaths:
        """Return the stage's fixed paths."""
        reports = Path(reports)
        return cls(
            reports / "report.md",
            reports / "report.html",
            reports / "comparison.json",
            reports / "plots",
            Path(figures),
        )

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
    def reliability_figure(self) -> Path:
        """Return the path of the reliability diagram of the forecasts' standard deviations."""
        return self.figures / "reliability.png"

    @property
    def navigation_figure(self) -> Path:
        """Return the path of the position-error-against-time figure of the navigate stage."""
        return self.figures / "navigation_error.png"

    @property
    def plan_figure(self) -> Path:
        """Return the path of the plan view of one outage."""
        return self.figures / "navigation_plan.png"

    @property
    def distance_figure(self) -> Path:
        """Return the path of the distance-error-against-outage-length figure."""
        return self.figures / "outage_distance.png"

    @property
    def improvement_figure(self) -> Path:
        """Return the path of the per-fold improvement-over-MA figure (with CI bars)."""
        return self.figures / "fold_improvement.png"


@dataclass(frozen=True)
class Inputs:
    metrics: dict  # metrics.json
    predictions: dict[str, pd.DataFrame]  # fold (its test mission) -> predictions table
    horizon: dict | None = None  # reports/horizon.json
    navigation: dict | None = None  # reports/navigation.json
    dataset: dict | None = None  # data/dataset/summary.json
    truth: dict[str, pd.DataFrame] | None = None  # mission -> t_s, speed at every epoch (the trace figures)
    tuning: dict | None = None  # reports/tuning/summary.json
    best_params: dict | None = None  # reports/tuning/best_params.yaml
    trials: pd.DataFrame | None = None  # reports/tuning/trials.csv
    tuning_figures: tuple[Path, ...] = ()  # the tune stage's figures, embedded when present
    calibration: dict | None = None  # reports/calibration.json
    params: dict | None = None  # the configuration (params.yaml)
    provenance: dict | None = None  # name -> value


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
    return {
        m: pd.DataFrame({"t_s": t_s[mission == m], "speed": np.linalg.norm(target[mission == m], axis=1)})
        for m in missions
        if (mission == m).any()
    }


def read_inputs(
    metrics_path: Path,
    predictions_dir: Path,
    dataset_dir: Path,
    tuning_dir: Path,
    figures_dir: Path,
    calibration_path: Path,
    params: dict | None = None,
    provenance: dict | None = None,
    horizon_path: Path | None = None,
    navigation_path: Path | None = None,
) -> Inputs:
    """Return the report's inputs; the horizon, dataset, tuning and calibration files may be missing."""
    metrics_path = Path(metrics_path)
    if not metrics_path.exists():
        raise InputError(f"{metrics_path}: missing; run the evaluate stage first (dvc repro evaluate)")
    metrics = read_json(metrics_path)
    predictions = {}
    for fold in metrics["folds"]:
        path = Path(predictions_dir) / f"{fold}.csv"
        if not path.exists():
            raise InputError(f"{path}: missing; metrics.json has fold {fold} (dvc repro train@{fold})")
        predictions[fold] = pd.read_csv(path)
    tuning_dir, figures_dir = Path(tuning_dir), Path(figures_dir)
    best = tuning_dir / "best_params.yaml"
    trials = tuning_dir / "trials.csv"
    figures = tuple(
        p for p in (figures_dir / "tuning_importance.png", figures_dir / "tuning_history.png") if p.exists()
    )
    return Inputs(
        metrics=metrics,
        predictions=predictions,
        horizon=_optional_json(Path(horizon_path)) if horizon_path is not None else None,
        navigation=_optional_json(Path(navigation_path)) if navigation_path is not None else None,
        dataset=_optional_json(Path(dataset_dir) / "summary.json"),
        truth=read_truth(Path(dataset_dir) / "samples.npz", list(metrics["folds"])),
        tuning=_optional_json(tuning_dir / "summary.json"),
        best_params=yaml.safe_load(best.read_text()) if best.exists() else None,
        trials=pd.read_csv(trials) if trials.exists() else None,
        tuning_figures=figures,
        calibration=_optional_json(Path(calibration_path)),
        params=params,
        provenance=provenance,
    )


def provenance(params: dict, commit: str) -> dict[str, str]:
    """Return what produced the report: commit, seed, profile, package versions and this machine."""
    out = {
        "git commit": commit,
        "profile": str(params.get("profile_name")),
        "seed": str(params.get("seed")),
        "data.raw_dir": str(params.get("data", {}).get("raw_dir")),
    }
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
