"""The report stage: every section in reading order, its figures, the comparison metrics and the CSVs of
`dvc plots show`, written as report.md and report.html.

Nothing in it depends on the clock, so the same inputs give the same bytes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.config import simulated_missions
from stbeamsnet.io import atomic_dir, atomic_file, write_json
from stbeamsnet.names import MA, MODEL, NETWORKS, ORACLE, label, track_label
from stbeamsnet.plots import (
    curves_figure,
    density_grid,
    error_density_figure,
    improvement_figure,
    kde,
    plan_figure,
    reliability_figure,
    speed,
    trace_figure,
)
from stbeamsnet.reporting import verdict
from stbeamsnet.reporting.context import data_section, provenance_section, tuning_section
from stbeamsnet.reporting.inputs import Inputs, ReportPaths
from stbeamsnet.reporting.numbers import comparison, error_stats, methods, pooled, pooled_errors
from stbeamsnet.reporting.render import Block, heading, to_html, to_markdown
from stbeamsnet.reporting.sections import (
    cost_section,
    density_legend,
    density_section,
    folds_table,
    headline,
    horizon_section,
    noise_floor_section,
    table2,
    trace_section,
)
from stbeamsnet.reporting.spread import navigation_section, uncertainty_section


def build(inputs: Inputs, figures: dict[str, Path], traces: dict[str, Path]) -> list[Block]:
    """Return the report's blocks, in reading order; `figures` may hold "density", "improvement", "rmse" (against
    the horizon) and "distance"."""
    params = inputs.params or {}
    raw = params.get("data", {}).get("raw_dir")
    about = [f"{params['profile_name']} profile"] if params.get("profile_name") else []
    if raw:  # a reader must see at once whether these are the simulated missions or a vehicle's logs
        simulated = simulated_missions(raw, params.get("paths", {}).get("simulated"))
        about.append("simulated missions" if simulated else f"missions from {raw}")
    title = "ST-BeamsNet: forecasts during complete DVL outages" + (f" ({', '.join(about)})" if about else "")
    names = methods(inputs.metrics)
    stats = error_stats(inputs.predictions, names)
    missions = [m["mission"] for m in (inputs.dataset or {}).get("missions", [])]
    return (
        [heading(title, level=1)]
        + headline(inputs.metrics, inputs.predictions, missions)
        + verdict.headline(inputs.metrics)
        + table2(inputs.metrics)
        + verdict.section(inputs.metrics, figures.get("improvement"))
        + noise_floor_section(inputs.metrics)
        + folds_table(inputs.metrics, inputs.predictions)
        + density_section(stats, shown_methods(names), figures.get("density"))
        + trace_section(traces)
        + horizon_section(inputs.horizon, names, figures.get("rmse"))
        + cost_section(inputs.horizon, names, figures.get("distance"))
        + uncertainty_section(
            inputs.metrics, inputs.horizon, figures.get("reliability"), params.get("evaluate", {}).get("prior_epochs")
        )
        + navigation_section(
            inputs.navigation, {k: figures[k] for k in ("navigation", "plan") if k in figures}, inputs.horizon
        )
        + tuning_section(inputs)
        + data_section(inputs)
        + provenance_section(inputs.provenance)
    )


def shown_methods(names: list[str]) -> list[str]:
    """Return the methods of the density figure: the paper's two when present, else all."""
    return [m for m in (MODEL, MA) if m in names] or names


def write_plot_data(inputs: Inputs, shown: list[str], folder: Path) -> dict[str, Path]:
    """Write the CSVs of `dvc plots show`: the error densities (Fig. 4) and every scored epoch's speeds."""
    folder = Path(folder)
    table_ = pooled(inputs.predictions)
    errors = pooled_errors(inputs.predictions, shown)
    grid = density_grid(errors)
    density = pd.DataFrame({"error_mps": grid, **{m: kde(e, grid) for m, e in errors.items()}})
    speeds = pd.DataFrame(
        {
            "sample": np.arange(len(table_)),
            "mission": table_["mission"],
            "t_s": table_["t_s"],
            "truth": speed(table_, "true"),
            **{m: speed(table_, m) for m in methods(inputs.metrics)},
        }
    )
    frames = {"density": density, "speed": speeds}
    if inputs.horizon is not None:
        h = inputs.horizon
        frames["horizon_rmse"] = pd.DataFrame(
            {"horizon_s": h["steps"], "elapsed_s": h["elapsed_s"], **{m: c["rmse"] for m, c in h["methods"].items()}}
        )
        distance = {m: c["distance_rms_m"] for m, c in h["methods"].items()}
        distance.update(
            {f"{m}_position": c["position_rms_m"] for m, c in h["methods"].items() if "position_rms_m" in c}
        )
        frames["outage_distance"] = pd.DataFrame({"horizon_s": h["steps"], **distance})
    if inputs.navigation is not None:
        nav = inputs.navigation
        frames["navigation"] = pd.DataFrame(
            {"horizon_s": nav["steps"], **{m: t["curve_m"] for m, t in nav["tracks"].items()}}
        )
        speeds = {m: t["speed_rmse_mps"] for m, t in nav["tracks"].items()}
        frames["navigation_speed"] = pd.DataFrame({"horizon_s": nav["steps"], **speeds})
    names = {
        "density": "error_density.csv",
        "speed": "speed.csv",
        "horizon_rmse": "horizon_rmse.csv",
        "outage_distance": "outage_distance.csv",
        "navigation": "navigation_error.csv",
        "navigation_speed": "navigation_speed.csv",
    }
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
    rmse = curves_figure(
        h["elapsed_s"],
        [("speed RMSE [m/s]", {m: h["methods"][m]["rmse"] for m in shown})],
        labels,
        "time since the last DVL measurement [s]",
        f"Speed RMSE through {h['outages']} complete outages",
        paths.horizon_figure,
        reference=ORACLE,
    )
    panels = [("RMS along-track distance error [m]", {m: h["methods"][m]["distance_rms_m"] for m in shown})]
    if h.get("nav_frame"):
        panels.append(("RMS horizontal position error [m]", {m: h["methods"][m]["position_rms_m"] for m in shown}))
    distance = curves_figure(
        h["elapsed_s"],
        panels,
        labels,
        "outage length [s]",
        "Error at the end of an outage, against its length",
        paths.distance_figure,
        reference=ORACLE,
    )
    out = {"rmse": rmse, "distance": distance}
    nav = inputs.navigation
    if nav is not None:
        curves = {m: t["curve_m"] for m, t in nav["tracks"].items()}
        out["navigation"] = curves_figure(
            nav["steps"],
            [("RMS horizontal position error [m]", curves)],
            {m: track_label(m) for m in curves},
            "time since the last DVL measurement [s]",
            "Position error through the outages, the EKF aided by each method",
            paths.navigation_figure,
            reference="dvl",
        )
        if nav.get("plan"):
            out["plan"] = plan_figure(
                nav["plan"], {m: track_label(m) for m in nav["plan"]["tracks"]}, paths.plan_figure
            )
    return out


def write_figures(inputs: Inputs, paths: ReportPaths) -> tuple[dict[str, Path], dict[str, Path]]:
    """Write the density figure, the per-fold improvement figure and one trace figure per test mission; return
    their paths."""
    names = methods(inputs.metrics)
    shown = shown_methods(names)
    stats = error_stats(inputs.predictions, shown)
    figures = {
        "density": error_density_figure(
            pooled_errors(inputs.predictions, shown), density_legend(stats, shown), paths.density_figure
        )
    }
    curves = {m: s["reliability"] for m, s in inputs.metrics.get("uncertainty", {}).items()}
    if curves:
        figures["reliability"] = reliability_figure(curves, {m: label(m) for m in curves}, paths.reliability_figure)
    gains = verdict.fold_gains(inputs.metrics)
    if gains:
        figures["improvement"] = improvement_figure(gains, {m: label(m) for m in gains}, paths.improvement_figure)
    traces = {}
    traced = [m for m in names if m in (*NETWORKS, MA)]  # the forecasters; the rest crowd the figure
    labels = {m: label(m) for m in names}
    with atomic_dir(paths.traces) as tmp:
        for fold, t in inputs.predictions.items():
            truth = (inputs.truth or {}).get(fold)
            trace_figure(t, fold, tmp / f"{fold}.png", traced, labels, truth)
            traces[fold] = paths.traces / f"{fold}.png"
    return figures, traces


def write_report(inputs: Inputs, paths: ReportPaths) -> list[Path]:
    """Write report.md, report.html, their figures, the comparison metrics and the plot CSVs; return the paths."""
    figures, traces = write_figures(inputs, paths)
    figures.update(write_horizon_figures(inputs, paths))
    plots = write_plot_data(inputs, shown_methods(methods(inputs.metrics)), paths.plots)
    write_json(paths.comparison, comparison(inputs.metrics, inputs.predictions, inputs.horizon))
    blocks = build(inputs, figures, traces)
    with atomic_file(paths.markdown) as f:
        f.write(to_markdown(blocks, paths.markdown.parent))
    with atomic_file(paths.html) as f:
        f.write(to_html(blocks))
    return [
        paths.markdown,
        paths.html,
        paths.comparison,
        *figures.values(),
        *traces.values(),
        *plots.values(),
    ]
