"""The hold-out's report (reports/holdout.md): the folds that shaped the configuration beside the missions no choice
has seen, the one-epoch case and the long outages."""

from __future__ import annotations

import numpy as np

from stbeamsnet.data.levelling import label
from stbeamsnet.names import ORACLE, track_label
from stbeamsnet.names import label as method_label
from stbeamsnet.reporting.spread import lowest_sentence, nees_cell

TITLE = "Missions no choice has seen"
RULE = "a new holdout.seed for every new configuration; never tune on it"


def _pct(x: float) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:+.1f}"


def markdown(result: dict) -> str:
    """Return the hold-out report: the folds that shaped the configuration beside the missions no choice has seen."""
    missions, methods, folds = list(result["missions"]), result["methods"], result["folds"] or {}
    models = result["models"]
    counts = ", ".join(f"{len(v)} {method_label(m)}" for m, v in models.items())
    lines = [
        f"# {TITLE}",
        "",
        f"{len(missions)} simulated missions ({', '.join(missions)}) drawn with holdout.seed = {result['seed']} "
        f"from the configuration's simulate.*, scored once by the models already trained ({counts}; commit "
        f"{result['commit']}), levelled with the IMU axes' signs the development missions chose "
        f"({label(result['levelling_axes'])}): {sum(m['outage_epochs'] for m in result['missions'].values())} "
        f"outage epochs under {result['noise_draws']} noise draws. ST-BeamsNet pools every fold x seed model; "
        "the ensemble is the mean forecast of all of them; the INS/DVL KF, MA-turn and ST-BeamsNet + MA-turn pool "
        "every configured run's, each with the constants and weights that run fitted.",
        "",
        f"**Rule: {RULE}.** `make holdout` after `make repro`.",
        "",
        "| method | the folds that shaped the configuration: RMSE [m/s] | vs MA [%] "
        "| missions no choice has seen: RMSE [m/s] | vs MA [%] | mean over missions [%] (95 % t interval) "
        "| better than MA | sign-flip p |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for m, v in methods.items():
        f, across = folds.get(m), v.get("across_missions")
        cells = [method_label(m), f"{f['rmse']:.4f}" if f else "n/a", _pct(f["vs_ma_pct"]) if f else "n/a"]
        cells += [f"{v['rmse']:.4f}", _pct(v["vs_ma_pct"])]
        if across:
            low, high = across["t_ci"]
            cells += [f"{_pct(across['mean_pct'])} ({_pct(low)} .. {_pct(high)})"]
            cells += [f"{across['better']} of {across['missions']}", f"{across['sign_flip_p']:.3f}"]
        else:
            cells += ["", "", ""]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Speed RMSE [m/s] per mission:", "", "| method | " + " | ".join(missions) + " |"]
    lines.append("|---|" + "---:|" * len(missions))
    for m, v in methods.items():
        lines.append(f"| {method_label(m)} | " + " | ".join(f"{v['missions'][n]['rmse']:.4f}" for n in missions) + " |")
    lines += horizon_markdown(result["horizon"])
    lines += coverage_markdown(result["coverage"])
    lines += navigation_markdown(result["navigation"])
    lines += lowest_markdown(result["horizon"], result["navigation"])
    return "\n".join(lines) + "\n"


def lowest_markdown(horizon: dict, navigation: dict) -> list[str]:
    """Return the steps of the hold-out's long outages at which an ST-BeamsNet forecaster or aided filter has the
    lowest speed RMSE, and who has it at the others."""
    return ["", lowest_sentence(horizon, navigation)]


def side_by_side(first: str, word: str, times: list, extra: list[str]) -> list[str]:
    """Return the header and rule of a table: the folds' figures at `times` [s], the hold-out's, then `extra`."""
    names = [f"folds {word} {t} s" for t in times] + [f"hold-out {word} {t} s" for t in times] + extra
    return [f"| {first} | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]


def horizon_markdown(horizon: dict) -> list[str]:
    """Return the hold-out report's long-outage section: speed RMSE at some steps, on the folds and on the hold-out,
    and the hold-out's horizontal position error at the last step."""
    steps, folds = horizon["steps"], horizon["folds"] or {}
    shown = [s for s in dict.fromkeys([1, 10, 30, steps[-1]]) if s in steps]
    at = [steps.index(s) for s in shown]
    methods = [m for m in horizon["methods"] if m != ORACLE] + [ORACLE]
    lines = [
        "",
        f"## Long outages of {steps[-1]} s",
        "",
        f"{horizon['outages']} outages of {steps[-1]} epochs, cut as the train stage cuts a test mission's and "
        "forecast recursively by every method; the folds' figures are the evaluate stage's (horizon.json). Speed "
        "RMSE [m/s] after each elapsed step, and the hold-out's RMS horizontal position error in the navigation "
        "frame after the last, from the speed forecasts alone (no filter).",
        "",
        *side_by_side("method", "at", shown, [f"hold-out position at {steps[-1]} s [m]"]),
    ]
    for m in methods:
        v, f = horizon["methods"][m], folds.get(m)
        cells = [f"{f[i]:.3f}" if f and i < len(f) else "n/a" for i in at] + [f"{v['rmse'][i]:.3f}" for i in at]
        lines.append(f"| {method_label(m)} | " + " | ".join(cells) + f" | {v['position_rms_m'][-1]:.1f} |")
    return lines


def coverage_markdown(coverage: dict) -> list[str]:
    """Return the hold-out report's uncertainty section: each method's 68 % / 95 % coverage through the long
    outages at some steps, on the folds and on the hold-out."""
    steps, folds = [str(s) for s in coverage["steps"]], coverage["folds"] or {}
    lines = [
        "",
        "## How sure each forecast is",
        "",
        "Each method's standard deviation through the same outages, rescaled to each mission's own level by its "
        "one-step errors before each outage where the run was (`evaluate.prior_epochs`) and calibrated on each "
        "configured run's validation missions, as the train stage does a test mission's (a variance scale per step "
        "and axis, the forecast sigma times a Student-t of its degrees of freedom). Coverage [%] of the central "
        "68.27 % / 95.45 % intervals, pooled over the axes; the folds' figures are the evaluate stage's "
        "(horizon.json).",
        "",
        *side_by_side("method", "at", steps, []),
    ]

    def cell(scores: dict | None, step: str) -> str:
        if not scores or step not in scores:
            return "n/a"
        return f"{100 * scores[step]['coverage_68']['pooled']:.1f} / {100 * scores[step]['coverage_95']['pooled']:.1f}"

    for m, v in coverage["methods"].items():
        cells = [cell(folds.get(m), s) for s in steps] + [cell(v, s) for s in steps]
        lines.append(f"| {method_label(m)} | " + " | ".join(cells) + " |")
    return lines


def navigation_markdown(navigation: dict) -> list[str]:
    """Return the hold-out report's navigation section: each EKF track's final horizontal position error after each
    outage length, on the folds and on the hold-out, and the hold-out's share of the distance and NEES."""
    lengths, folds = [str(L) for L in navigation["outage_s"]], navigation["folds"] or {}
    last = lengths[-1]
    tracks = navigation["tracks"]
    first = next(iter(tracks.values()))[last]
    lines = [
        "",
        "## Navigating through the outages",
        "",
        f"The navigate stage's EKF (docs/navigation.md) through the first {', '.join(lengths)} s of the same outages, "
        f"started where the last DVL epoch left it: {first['outages']} tracks per row (outages x noise draws x "
        "configured runs), each run with the Kalman filter it fitted, aided by each method's velocity and calibrated "
        "standard deviation. The "
        "folds' figures are the navigate stage's (navigation.json). Final horizontal position error [m] (RMS over "
        f"the outages); the hold-out's in % of the distance travelled and its mean NEES after {last} s with its 95 % "
        "bounds (of the effective number of independent outages: an outage's draws and runs repeat its dynamics; "
        "in bold inside them), "
        + (
            "its position covariance scaled per step as each run's fold calibrated it on its validation missions."
            if navigation.get("nees_calibrated")
            else "its position covariance as the EKF gives it (no navigation.json: not calibrated)."
        ),
        "",
        *side_by_side(
            "track", "after", lengths, [f"hold-out after {last} s [% of distance]", f"hold-out NEES after {last} s"]
        ),
    ]
    for t, v in tracks.items():
        f = folds.get(t)
        cells = [f"{f[L]['final_m']:.2f}" if f and L in f else "n/a" for L in lengths]
        nees = nees_cell(v[last]["nees"], *v[last]["nees_bounds"])
        cells += [f"{v[L]['final_m']:.2f}" for L in lengths] + [f"{v[last]['final_pct']:.1f}", nees]
        lines.append(f"| {track_label(t)} | " + " | ".join(cells) + " |")
    return lines
