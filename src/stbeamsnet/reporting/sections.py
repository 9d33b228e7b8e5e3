"""The report's result sections: Table 2 against MA, the noise floor, the folds, Fig. 4, the traces, the error
against the outage horizon and what it costs in distance."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.names import MA, MODEL, ORACLE, label
from stbeamsnet.plots import speed
from stbeamsnet.reporting.numbers import (
    AXIS_DECIMALS,
    DISTANCE_DECIMALS,
    ERROR_DECIMALS,
    GAIN_DECIMALS,
    METRICS,
    PAPER_FIG4,
    PAPER_MEAN_SPEED_MPS,
    PAPER_TABLE2,
    RATIO_DECIMALS,
    at_lengths,
    fmt,
    gain,
    improvements,
    methods,
    over_oracle,
    pooled,
)
from stbeamsnet.reporting.render import Block, heading, image, table, text


def best(cells: list[str], higher_is_better: bool, names: list[str] | None = None) -> list[str]:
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
    others = [m for m in names if m != MA] if MA in names else []
    gains = improvements(metrics)
    header = (
        ["metric"]
        + [label(m) for m in names]
        + [f"{label(m)} vs MA [%]" for m in others]
        + [f"paper {label(MODEL)}", f"paper {label(MA)}", f"paper {label(MODEL)} vs MA [%]"]
    )
    rows = []
    for key, name, d, higher in METRICS:
        paper = [PAPER_TABLE2[MODEL][key], PAPER_TABLE2[MA][key]]
        paper_gain = gain(paper[0], paper[1], higher)
        rows.append(
            [name]
            + best([fmt(overall[m][key], d) for m in names], higher, names)
            + [fmt(gains[m][key], GAIN_DECIMALS) for m in others]
            + [f"{p:.3f}" for p in paper]
            + [fmt(paper_gain, GAIN_DECIMALS)]
        )
    for axis in "xyz":
        ref = overall[MA]["vec_rmse"][axis] if MA in names else math.nan
        rows.append(
            [f"RMSE v_{axis} [m/s]"]
            + best([fmt(overall[m]["vec_rmse"][axis], AXIS_DECIMALS) for m in names], False, names)
            + [fmt(gain(overall[m]["vec_rmse"][axis], ref, False), GAIN_DECIMALS) for m in others]
            + ["-", "-", "-"]
        )
    return [
        heading("Comparison with the moving average (Table 2)"),
        text(
            "Speed metrics over the outage epochs of every test mission together (leave-one-mission-out), "
            "best method in bold (the oracle, a noise floor, is not a competitor). MA is the mean of the n "
            'past DVL vectors. "vs MA" is the improvement '
            "over MA in %: the relative reduction of an error, the relative increase of R^2 and VAF. "
            "The paper's columns are its published Table 2 (one test mission, mean speed "
            f"{PAPER_MEAN_SPEED_MPS} m/s). The per-axis rows are the RMSE of each body-frame component."
        ),
        table(header, rows),
    ]


def headline(metrics: dict, predictions: dict[str, pd.DataFrame], missions: Sequence[str] = ()) -> list[Block]:
    """Return the opening lines: how much ST-BeamsNet beats MA on RMSE, here and in the paper; of the dataset's
    `missions`, those that are no test mission are named."""
    table_ = pooled(predictions)
    others = [m for m in missions if m not in predictions]
    trains = f" ({', '.join(others)}: training and validation only)" if others else ""
    lines = [
        f"{len(predictions)} leave-one-mission-out folds{trains}, {len(table_)} outage epochs scored, "
        f"mean true speed at them {fmt(float(np.mean(speed(table_, 'true'))), 3)} m/s "
        f"(the paper's test mission: {PAPER_MEAN_SPEED_MPS} m/s). These are the folds that shaped the "
        'configuration: its levers were kept or dropped on their figures (docs/verdict.md, "How each lever was '
        "chosen\"); missions no choice has seen are `make holdout`'s (reports/holdout.md)."
    ]
    overall = metrics["overall"]
    across = metrics.get("verdict", {}).get("overall", {}).get(MODEL, {}).get("across_missions")
    if MODEL in overall and MA in overall:
        g = gain(overall[MODEL]["rmse"], overall[MA]["rmse"], False)
        paper = gain(PAPER_TABLE2[MODEL]["rmse"], PAPER_TABLE2[MA]["rmse"], False)
        verdict = "better" if g >= 0 else "worse"
        pooled_line = (
            f"RMSE {fmt(overall[MODEL]['rmse'], 4)} m/s against {fmt(overall[MA]['rmse'], 4)} m/s for MA: "
            f"{fmt(abs(g), GAIN_DECIMALS)} % {verdict}"
        )
        if across:  # what a new mission can expect: the missions are the units, not the epochs
            low, high = across["t_ci"]
            lines.append(
                f"**On the mean test mission {label(MODEL)} is {fmt(across['mean_pct'], GAIN_DECIMALS)} % better than "
                f"MA (95 % t-interval over the {across['missions']} missions {fmt(low, GAIN_DECIMALS)} .. "
                f"{fmt(high, GAIN_DECIMALS)}); pooled, {pooled_line}** (paper: {fmt(paper, GAIN_DECIMALS)} % better)."
            )
        else:
            lines.append(f"**{label(MODEL)} {pooled_line}** (paper: {fmt(paper, GAIN_DECIMALS)} % better).")
    ratios = over_oracle(metrics)
    if ratios:
        shown = [m for m in (MODEL, MA) if m in ratios]
        lines.append(
            f"Noise floor (oracle): RMSE {fmt(overall[ORACLE]['rmse'], 4)} m/s; "
            + ", ".join(f"{label(m)} is {fmt(ratios[m], RATIO_DECIMALS)} x it" for m in shown)
            + "."
        )
    return [text(line) for line in lines]


def noise_floor_section(metrics: dict) -> list[Block]:
    """Return the noise-floor section: each method's RMSE, its margin over MA and its multiple of the oracle's."""
    overall = metrics["overall"]
    if ORACLE not in overall:
        return []
    ratios, gains, floor = over_oracle(metrics), improvements(metrics), overall[ORACLE]["rmse"]
    rows = []
    for m in methods(metrics):
        margin = gains.get(m, {}).get("rmse", 0.0 if m == MA else math.nan)
        rows.append(
            [
                label(m),
                fmt(overall[m]["rmse"], 4),
                fmt(margin, GAIN_DECIMALS),
                fmt(ratios.get(m, 1.0), RATIO_DECIMALS),
                fmt(overall[m]["rmse"] - floor, 4),
            ]
        )
    return [
        heading("Noise floor: how much is left to gain"),
        text(
            "The oracle knows the true velocity change from each of the n measured epochs before an outage "
            "to the missing one, moves each noisy past vector by it and averages them: its error is the DVL "
            "measurement noise alone, a floor that no forecaster from the same inputs beats by much. "
            "\"x oracle\" is a method's RMSE as a multiple of the oracle's (1.00 would leave nothing to gain); "
            '"above the floor" is the RMSE minus the oracle\'s.'
        ),
        table(["method", "RMSE [m/s]", "vs MA [%]", "x oracle", "above the floor [m/s]"], rows),
    ]


def horizon_section(horizon: dict | None, names: list[str], figure: Path | None) -> list[Block]:
    """Return the long-outage section: each method's speed RMSE at every step of the outage, and its figure."""
    blocks = [heading("Longer outages: error against the outage horizon")]
    if horizon is None:
        return blocks + [
            text(
                "No long-outage evaluation (`reports/horizon.json`); the train and evaluate stages "
                "write it (`dvc repro evaluate`)."
            )
        ]
    shown = [m for m in names if m in horizon["methods"]] + [m for m in horizon["methods"] if m not in names]
    steps = horizon["steps"]
    blocks.append(
        text(
            f"{horizon['outages']} complete outages of {steps[-1] if steps else 0} DVL epochs on the test missions, "
            "one starting after every n measured epochs. Through an outage the IMU keeps arriving; each method "
            "forecasts every missing epoch from that interval's IMU window and its n last vectors, its own forecasts "
            "once the measured ones run out. The oracle moves the n vectors measured before the outage by the true "
            "velocity change. Speed RMSE at each step over all outages, the best method (oracle aside) in bold."
        )
    )
    rows = []
    for i, s in enumerate(steps):
        rows.append(
            [str(s), fmt(horizon["elapsed_s"][i], 2)]
            + best([fmt(horizon["methods"][m]["rmse"][i], 4) for m in shown], False, shown)
        )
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
    blocks.append(
        text(
            "Each method's forecast speed integrated over an outage, minus the true distance travelled: the "
            "along-track distance error at the outage's end, RMS over the outages, for each outage length. "
            + (
                "On these simulated missions the GT attitude is exact, so the body-frame forecasts are also rotated "
                "into the navigation frame with it and integrated: the horizontal position error at the outage's end."
                if nav
                else "The missions are not the simulated ones (`data.raw_dir` is not `paths.simulated`): the GT "
                "attitude is not exact, so no navigation-frame position error is given."
            )
        )
    )
    header = ["outage length [s]"] + [f"{label(m)} distance [m]" for m in shown]
    header += [f"{label(m)} position [m]" for m in shown] if nav else []
    rows = []
    for i in at_lengths(horizon):
        row = [str(horizon["steps"][i])]
        row += best([fmt(horizon["methods"][m]["distance_rms_m"][i], DISTANCE_DECIMALS) for m in shown], False, shown)
        if nav:
            row += best(
                [fmt(horizon["methods"][m]["position_rms_m"][i], DISTANCE_DECIMALS) for m in shown], False, shown
            )
        rows.append(row)
    blocks.append(table(header, rows))
    if figure is not None:
        blocks.append(
            image(
                figure,
                "RMS along-track distance error"
                + (" and horizontal position error" if nav else "")
                + " at the end of an outage, against its length, per method.",
            )
        )
    return blocks


def folds_table(metrics: dict, predictions: dict[str, pd.DataFrame]) -> list[Block]:
    """Return the leave-one-mission-out section: each fold's RMSE per method, mean and std over folds."""
    names = methods(metrics)
    with_gain = MODEL in names and MA in names
    header = ["test mission", "outage epochs"] + [f"{label(m)} RMSE [m/s]" for m in names]
    header += [f"{label(MODEL)} vs MA [%]"] if with_gain else []
    rows, fold_gains = [], []
    for fold, values in metrics["folds"].items():
        row = [fold, str(len(predictions[fold]))] + best([fmt(values[m]["rmse"], 4) for m in names], False, names)
        if with_gain:
            fold_gains.append(gain(values[MODEL]["rmse"], values[MA]["rmse"], False))
            row.append(fmt(fold_gains[-1], GAIN_DECIMALS))
        rows.append(row)
    overall = metrics["overall"]
    for name, key, stat in (("mean over folds", "fold_mean", np.mean), ("std over folds", "fold_std", np.std)):
        row = [name, ""] + [fmt(overall[m][key]["rmse"], 4) for m in names]
        rows.append(row + ([fmt(float(stat(fold_gains)), GAIN_DECIMALS)] if with_gain else []))
    row = ["all outage epochs", str(sum(len(t) for t in predictions.values()))]
    row += [fmt(overall[m]["rmse"], 4) for m in names]
    if with_gain:
        row.append(fmt(gain(overall[MODEL]["rmse"], overall[MA]["rmse"], False), GAIN_DECIMALS))
    rows.append(row)
    return [
        heading("Leave-one-mission-out folds"),
        text(
            "Fold i trains on the other missions and is scored on the outage epochs of mission i. "
            "The std is the population std (ddof 0) over folds; the last row pools every fold's epochs "
            "(Table 2). The improvement rows are the mean and std of the per-fold improvements."
        ),
        table(header, rows),
    ]


def density_section(stats: dict, shown: list[str], figure: Path | None) -> list[Block]:
    """Return the Fig. 4 section: each method's speed-error mean and variance, the paper's, the density figure."""
    md, vd = ERROR_DECIMALS
    rows = []
    for m, s in stats.items():
        paper = PAPER_FIG4.get(m)
        rows.append(
            [
                label(m),
                fmt(s["mean_mps"], md),
                fmt(s["var_mps2"], vd),
                f"{paper['mean']:.3f}" if paper else "-",
                f"{paper['var']:.3f}" if paper else "-",
            ]
        )
    blocks = [
        heading("Speed error density (Fig. 4)"),
        text("Speed error |v_forecast| - |v_true| at the outage epochs of every test mission together."),
        table(["method", "mean [m/s]", "variance [(m/s)^2]", "paper mean [m/s]", "paper variance"], rows),
    ]
    if figure is not None:
        blocks.append(
            image(
                figure,
                "Probability density of the speed errors of "
                + " and ".join(label(m) for m in shown)
                + " (lines: Gaussian kernel density; "
                "shading: histogram), mean and variance in the legend.",
            )
        )
    return blocks


def density_legend(stats: dict, shown: list[str]) -> dict[str, str]:
    """Return the figure's legend text of each shown method, at the report's precision."""
    md, vd = ERROR_DECIMALS
    return {m: f"{label(m)}: mean {fmt(stats[m]['mean_mps'], md)}, var {fmt(stats[m]['var_mps2'], vd)}" for m in shown}


def trace_section(figures: dict[str, Path]) -> list[Block]:
    """Return the forecast-vs-truth figures, one per test mission."""
    blocks = [
        heading("Forecasts of each test mission"),
        text(
            "Top: the clean speed (line) and each method's forecast at the outage epochs (dots). "
            "Bottom: the forecast speed minus the true speed. Ticks on the time axis mark the outage epochs."
        ),
    ]
    return blocks + [image(path, f"Test mission {fold}.") for fold, path in figures.items()]
