"""Figures: forecast-vs-truth traces of a test mission, the speed-error density of the paper's Fig. 4,
error curves against the outage horizon, the tuning history and the hyper-parameter importance.

Every figure is saved by `save`, without the Software metadata, so equal data give equal bytes.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from stbeamsnet.io import atomic_file  # noqa: E402
from stbeamsnet.names import columns, methods_of, true_columns  # noqa: E402


def speed(table: pd.DataFrame, prefix: str) -> np.ndarray:
    """Return the speed of the vectors `<prefix>_vx..vz` (or `vx_true..` for prefix 'true')."""
    cols = true_columns() if prefix == "true" else columns(prefix)
    return np.linalg.norm(table[cols].to_numpy(), axis=1)


def forecast_figure(table: pd.DataFrame, title: str, path: Path, methods: list[str] | None = None) -> Path:
    """Write a figure of each method's forecast speed against the truth at the outage epochs."""
    methods = methods or methods_of(table)
    fig, ax = plt.subplots(figsize=(9, 3.2))
    t = table["t_s"].to_numpy()
    ax.plot(t, speed(table, "true"), "k-", lw=1.5, label="truth (clean DVL)")
    for m in methods:
        ax.plot(t, speed(table, m), ".-", lw=0.8, ms=3, label=m)
    ax.set_xlabel("time [s] (outage epochs)")
    ax.set_ylabel("speed [m/s]")
    ax.set_title(f"Forecast vs truth during outages: {title}")
    ax.legend(ncol=len(methods) + 1, fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return save(fig, path)


def save(fig, path: Path) -> Path:
    """Return `path` after writing `fig` to it atomically as a PNG with no version or date in it, and closing it."""
    with atomic_file(Path(path), "wb") as f:
        fig.savefig(f, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    return Path(path)


def kde(values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Return the Gaussian kernel density of `values` on `grid` (Silverman's bandwidth)."""
    values = np.asarray(values, dtype=np.float64)
    spread = min(np.std(values), (np.percentile(values, 75) - np.percentile(values, 25)) / 1.349)
    bw = 0.9 * (spread if spread > 0 else max(np.std(values), 1e-6)) * len(values) ** -0.2
    z = (np.asarray(grid, dtype=np.float64)[:, None] - values[None, :]) / bw
    return np.exp(-0.5 * z**2).sum(axis=1) / (len(values) * bw * np.sqrt(2 * np.pi))


def density_grid(errors: dict[str, np.ndarray], n: int = 401) -> np.ndarray:
    """Return `n` error values spanning every method's errors with a margin on both sides."""
    pooled = np.concatenate([np.asarray(e, dtype=np.float64) for e in errors.values()])
    lo, hi = float(pooled.min()), float(pooled.max())
    margin = 0.15 * (hi - lo) if hi > lo else 0.1
    return np.linspace(lo - margin, hi + margin, n)


def error_density_figure(errors: dict[str, np.ndarray], labels: dict[str, str], path: Path) -> Path:
    """Write the probability density of each method's speed errors, its mean and variance in the legend (Fig. 4).

    `labels` maps a method to its legend text; the caller prints the same mean and variance in the report.
    """
    grid = density_grid(errors)
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for i, (method, e) in enumerate(errors.items()):
        colour = f"C{i}"
        ax.hist(e, bins=30, density=True, color=colour, alpha=0.18)
        ax.plot(grid, kde(e, grid), "-", color=colour, lw=1.8, label=labels[method])
    ax.axvline(0.0, color="k", lw=0.6)
    ax.set_xlabel("speed error |v_forecast| - |v_true| [m/s]")
    ax.set_ylabel("probability density")
    ax.set_title("Speed error density at the outage epochs (all test missions)", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return save(fig, path)


def trace_figure(
    table: pd.DataFrame,
    title: str,
    path: Path,
    methods: list[str],
    labels: dict[str, str],
    truth: pd.DataFrame | None = None,
) -> Path:
    """Write a mission's forecast speeds and speed errors at the outage epochs against the truth.

    `truth` (t_s, speed at every epoch of the mission) draws the clean speed between outages too;
    without it the truth is drawn at the outage epochs only. The outage epochs are marked by ticks.
    """
    table = table.sort_values("t_s", kind="stable")  # a faster DVL's phases come one after the other
    t = table["t_s"].to_numpy()
    s_true = speed(table, "true")
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 4.8), sharex=True, height_ratios=(2, 1))
    if truth is not None:
        truth = truth.sort_values("t_s", kind="stable")
        top.plot(truth["t_s"], truth["speed"], "k-", lw=1.0, label="truth (every epoch)")
    else:
        top.plot(t, s_true, "k-", lw=1.0, label="truth (outage epochs)")
    for ax in (top, bottom):
        # Ticks along the bottom edge mark the outage epochs without hiding the traces.
        ax.plot(t, np.zeros_like(t), "|", color="0.5", ms=6, transform=ax.get_xaxis_transform())
    for i, m in enumerate(methods):
        s = speed(table, m)
        top.plot(t, s, ".", color=f"C{i}", ms=4, label=labels[m])
        bottom.plot(t, s - s_true, ".-", color=f"C{i}", lw=0.6, ms=3)
    bottom.axhline(0.0, color="k", lw=0.6)
    top.set_ylabel("speed [m/s]")
    bottom.set_ylabel("error [m/s]")
    bottom.set_xlabel("time [s] (ticks: outage epochs, where the DVL vector is removed)")
    top.set_title(f"Forecasts during the outages of test mission {title}", fontsize=10)
    top.legend(ncol=min(4, len(methods) + 1), fontsize=7, loc="best", framealpha=0.8)  # within the axes
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return save(fig, path)


def curves_figure(
    x,
    panels: list[tuple[str, dict[str, list[float]]]],
    labels: dict[str, str],
    xlabel: str,
    title: str,
    path: Path,
    reference: str | None = None,
) -> Path:
    """Write one panel per (y label, {method: values against x}); the `reference` method is drawn dashed black.

    A method keeps its colour in every panel. The y axis is logarithmic: errors that grow with the
    horizon span decades between methods, and the small ones matter as much.
    """
    fig, axes = plt.subplots(
        1, len(panels), figsize=(5.0 + 4.6 * len(panels), 3.6), squeeze=False, layout="constrained"
    )
    colours = {m: f"C{i}" for i, m in enumerate(dict.fromkeys(m for _, curves in panels for m in curves))}
    for ax, (ylabel, curves) in zip(axes[0], panels):
        for m, values in curves.items():
            style = dict(color="k", ls="--", lw=1.2) if m == reference else dict(color=colours[m], ls="-", lw=1.5)
            ax.plot(x, values, marker=".", ms=4, label=labels[m], **style)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_xlim(left=0)
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    # One legend beside the panels: inside the first, it hid the first seconds, where the methods part.
    handles = {}
    for ax in axes[0]:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, handle)
    fig.legend(handles.values(), handles.keys(), loc="outside right upper", fontsize=8)
    fig.suptitle(title, fontsize=10)
    return save(fig, path)


def tuning_history_figure(study, path: Path) -> Path:
    """Write the validation loss of every trial and the best so far, by trial number."""
    from optuna.trial import TrialState

    fig, ax = plt.subplots(figsize=(7, 3.4))
    trials = study.get_trials(deepcopy=False)
    for state, style in ((TrialState.COMPLETE, "o"), (TrialState.PRUNED, "x")):
        shown = [t for t in trials if t.state == state and t.value is not None]
        label = "complete" if state == TrialState.COMPLETE else "pruned (last epoch's loss)"
        ax.plot([t.number for t in shown], [t.value for t in shown], style, label=label)
    complete = sorted((t.number, t.value) for t in trials if t.state == TrialState.COMPLETE)
    if complete:
        ax.step(
            [n for n, _ in complete],
            np.minimum.accumulate([v for _, v in complete]),
            "k-",
            where="post",
            lw=1,
            label="best so far",
        )
        ax.set_yscale("log" if min(v for _, v in complete) > 0 else "linear")
    else:
        ax.text(0.5, 0.5, "no complete trial yet", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("trial")
    ax.set_ylabel("validation loss")
    ax.set_title(f"Tuning history ({study.study_name})", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save(fig, path)


def importance_figure(values: dict[str, float] | str, n_complete: int, path: Path) -> Path:
    """Write a bar chart of the importances, or the reason there are none."""
    fig, ax = plt.subplots(figsize=(6, 3.2))
    if isinstance(values, str):
        ax.text(0.5, 0.5, values, ha="center", va="center", wrap=True, transform=ax.transAxes)
        ax.set_axis_off()
    else:
        names = list(values)[::-1]
        ax.barh(names, [values[n] for n in names])
        ax.set_xlabel("importance (fANOVA, complete trials)")
    ax.set_title(f"Hyper-parameter importance ({n_complete} complete trials)", fontsize=9)
    fig.tight_layout()
    return save(fig, path)


def improvement_figure(
    gains: dict[str, dict[str, tuple[float, float, float]]], labels: dict[str, str], path: Path
) -> Path:
    """Write each method's improvement over MA [%] on every fold as a point with its CI bar, methods side by side."""
    folds = list(dict.fromkeys(f for per_fold in gains.values() for f in per_fold))
    fig, ax = plt.subplots(figsize=(max(6.4, 0.8 * len(folds) + 2) + 2.4, 3.6), layout="constrained")
    width = 0.8 / max(len(gains), 1)
    for i, (method, per_fold) in enumerate(gains.items()):
        x = np.array([folds.index(f) for f in per_fold]) + (i - (len(gains) - 1) / 2) * width
        value, low, high = (np.array([per_fold[f][j] for f in per_fold]) for j in range(3))
        ax.errorbar(
            x, value, yerr=[value - low, high - value], fmt="o", ms=4, capsize=3, color=f"C{i}", label=labels[method]
        )
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xticks(range(len(folds)), folds, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("improvement over MA [%]")
    ax.set_title("Per test mission: improvement over MA, 95 % CI", fontsize=10)
    fig.legend(loc="outside right upper", fontsize=8)  # beside the axes: inside, it hid the low bars of a mission
    ax.grid(alpha=0.3, axis="y")
    return save(fig, path)


def reliability_figure(curves: dict[str, dict[str, list[float]]], labels: dict[str, str], path: Path) -> Path:
    """Write the reliability diagram: each method's observed coverage against the nominal level of its central
    intervals, pooled over the axes; the diagonal is a calibrated forecast."""
    fig, ax = plt.subplots(figsize=(4.6, 4.2))
    ax.plot([0, 1], [0, 1], color="k", ls="--", lw=1, label="calibrated")
    for i, (m, c) in enumerate(curves.items()):
        ax.plot(c["nominal"], c["observed"], marker="o", ms=4, color=f"C{i}", label=labels[m])
    ax.set_xlabel("nominal coverage of the central interval")
    ax.set_ylabel("observed coverage on the test missions")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.suptitle("Reliability of the forecast standard deviation (one missing epoch)", fontsize=10)
    fig.tight_layout()
    return save(fig, path)


def plan_figure(plan: dict, labels: dict[str, str], path: Path) -> Path:
    """Write one outage in plan view (east right, north up): the GT path and each track with its 2-sigma
    horizontal position ellipse every tenth of the outage and at its end."""
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    truth = np.asarray(plan["truth"])
    ax.plot(truth[:, 1], truth[:, 0], color="k", lw=2, label="GT")
    ax.plot([0], [0], "k^", ms=7)
    t = np.linspace(0, 2 * np.pi, 60)
    circle = np.stack([np.cos(t), np.sin(t)])  # (2, 60)
    for i, (name, track) in enumerate(plan["tracks"].items()):
        p, cov = np.asarray(track["position"]), np.asarray(track["cov"])
        ax.plot(p[:, 1], p[:, 0], color=f"C{i}", lw=1.5, label=labels[name])
        every = max(len(p) // 10, 1)
        for j in [*range(every - 1, len(p) - 1, every), len(p) - 1]:
            # 2 sigma: the root of the covariance applied to a circle of radius 2, in (north, east).
            values, vectors = np.linalg.eigh(cov[j])
            ellipse = vectors @ (2 * np.sqrt(np.maximum(values, 0))[:, None] * circle) + p[j][:, None]
            ax.plot(ellipse[1], ellipse[0], color=f"C{i}", lw=0.7, alpha=0.6)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(f"One {len(truth)} s outage of {plan['fold']} (draw 0), with 2-sigma ellipses", fontsize=10)
    fig.tight_layout()
    return save(fig, path)
