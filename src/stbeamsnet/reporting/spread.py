"""The report's section on forecast uncertainty: how well each method's standard deviation covers its error."""

from __future__ import annotations

from pathlib import Path

from stbeamsnet.names import DVL, NETWORKS, ORACLE, label, track_label
from stbeamsnet.reporting.numbers import COST_LENGTHS_S, fmt
from stbeamsnet.reporting.render import Block, heading, image, table, text

STEPS = ("1", "10", "30", "60")  # the outage steps the goal names, those the horizon has


def uncertainty_section(
    metrics: dict, horizon: dict | None, figure: Path | None, prior_epochs: float | None = None
) -> list[Block]:
    """Return the uncertainty section: coverage, NLL, CRPS and sharpness at one missing epoch, the coverage at a
    few steps of the long outages, and the reliability diagram; `prior_epochs`: evaluate.prior_epochs, the mission
    scale's nu0 (None: no mission scale)."""
    blocks = [heading("How sure each forecast is: coverage of its standard deviation")]
    one = metrics.get("uncertainty")
    if not one:
        return blocks + [text("No uncertainty scores in `metrics.json`: rerun the train and evaluate stages.")]
    blocks.append(
        text(
            "Each method's per-axis standard deviation: the Kalman filter's own variance, MA's from the noise model "
            "and the spread of its past vectors, the network's a constant; each then scaled per outage step and axis "
            "to the fold's validation missions (a variance scale, never the test mission). That scale comes from "
            "one mission's few outages, so a forecast is sigma times a Student-t of the scale's effective degrees of "
            "freedom (about the number of outages late in an outage, up to the number of rows at its first "
            "step), not a Gaussian. "
            + (
                "Before that scale, every outage's standard deviations are multiplied by the root of its mission's "
                "own variance ratio: the method's one-step errors against the DVL measured before the outage, over "
                "those of the validation mission, shrunk towards 1 by a prior worth "
                f"{prior_epochs:g} epochs (`evaluate.prior_epochs`), since missions differ more than one validation "
                "mission shows. "
                if prior_epochs is not None
                else ""
            )
            + "A calibrated forecast covers 68.3 % and 95.4 % of the errors with its central "
            "intervals of those levels (sigma times the t's quantiles). NLL and CRPS (`scoringrules`, of that t) are "
            "per axis and averaged; lower is better for both, and for the sharpness (the mean sigma) at equal "
            "coverage."
        )
    )
    rows = [
        [
            label(m),
            fmt(100 * s["coverage_68"]["pooled"], 1),
            fmt(100 * s["coverage_95"]["pooled"], 1),
            fmt(s["nll"]["pooled"], 3),
            fmt(s["crps_mps"]["pooled"], 4),
            fmt(s["sharpness_mps"]["pooled"], 4),
        ]
        for m, s in one.items()
    ]
    header = ["method", "68 % coverage [%]", "95 % coverage [%]", "NLL", "CRPS [m/s]", "sharpness [m/s]"]
    blocks.append(table(header, rows))
    long = (horizon or {}).get("uncertainty")
    if long:
        steps = [s for s in STEPS if any(s in v for v in long.values())]
        cells = [
            [label(m)]
            + [
                f"{fmt(100 * v[s]['coverage_68']['pooled'], 0)} / {fmt(100 * v[s]['coverage_95']['pooled'], 0)}"
                if s in v
                else "-"
                for s in steps
            ]
            for m, v in long.items()
        ]
        blocks.append(text("Through the long outages: 68 % / 95 % coverage [%] at a few steps, pooled over the axes."))
        blocks.append(table(["method"] + [f"step {s}" for s in steps], cells))
    if figure is not None:
        blocks.append(image(figure, "Observed against nominal coverage of the central intervals, one missing epoch."))
    return blocks


def clock_text(clocks: dict[str, dict]) -> str:
    """Return what the folds' GT clock offsets (navigation.json's gt_clocks) were and what they bought."""

    def span(values: list[float], digits: int) -> str:
        low, high = fmt(min(values), digits), fmt(max(values), digits)
        return low if low == high else f"{low} .. {high}"

    a = [c["attitude_s"] for c in clocks.values()]
    b = [c["position_s"] for c in clocks.values()]
    stamped = [c["dvl_misfit_mps"]["as_stamped"] for c in clocks.values()]
    read = [c["dvl_misfit_mps"]["as_read"] for c in clocks.values()]
    return (
        "The GT is read at the DVL's clock: each fold measures how much later the GT attitude and the GT position "
        "were logged on its other missions, never its test mission (the pair that fits the DVL best to the GT "
        f"velocity, `navigation/clocks.py`). Attitude {span(a, 1)} s, position {span(b, 1)} s later; the RMS "
        f"horizontal misfit of those missions' DVL to the GT velocity is {span(read, 3)} m/s so read, "
        f"{span(stamped, 3)} m/s as stamped."
    )


def lowest_per_step(horizon: dict, nav: dict) -> list[tuple[str, bool]]:
    """Return at each step the lowest speed RMSE's name among the forecasters (horizon.json, the oracle aside) and
    the aided filters (navigation.json, the true DVL's floor aside), and whether it is an ST-BeamsNet one."""
    speeds = {(m, False): c["rmse"] for m, c in horizon["methods"].items() if m != ORACLE}
    speeds.update({(t, True): s["speed_rmse_mps"] for t, s in nav["tracks"].items() if t != DVL})
    out = []
    for i in range(min(len(c) for c in speeds.values())):
        (name, aided), _ = min(speeds.items(), key=lambda kv: kv[1][i])
        out.append((track_label(name) if aided else label(name), name in NETWORKS))
    return out


def lowest_sentence(horizon: dict, nav: dict) -> str:
    """Return at how many steps an ST-BeamsNet forecaster or aided filter has the lowest speed RMSE of all
    (`lowest_per_step`), and who has it at the others, each run of steps once."""
    lowest = lowest_per_step(horizon, nav)
    lost: list[list] = []  # [first step, last step, name] of each run of steps lost
    for k, (name, st) in enumerate(lowest, start=1):
        if st:
            continue
        if lost and lost[-1][1] == k - 1 and lost[-1][2] == name:
            lost[-1][1] = k
        else:
            lost.append([k, k, name])
    said = [f"{a}-{b} ({name})" if b > a else f"{a} ({name})" for a, b, name in lost]
    won = sum(st for _, st in lowest)
    return (
        f"Of all the forecasters and aided filters (the oracle and the true DVL's floor aside), an ST-BeamsNet one "
        f"has the lowest speed RMSE at {won} of the {len(lowest)} steps"
        + (f"; the others: {', '.join(said)}." if said else ".")
    )


def speed_blocks(horizon: dict | None, nav: dict) -> list[Block]:
    """Return the aided filters' speed RMSE at a few steps beside the best forecaster's, and the steps at which an
    ST-BeamsNet forecaster or filter has the lowest of all."""
    if horizon is None:
        return []
    tracks = {t: s for t, s in nav["tracks"].items() if t != DVL}
    last = len(nav["steps"])
    rows = []
    for k in sorted({k for k in (*COST_LENGTHS_S, last) if k <= last}):
        forecasters = {m: c["rmse"][k - 1] for m, c in horizon["methods"].items() if m != ORACLE}
        m = min(forecasters, key=forecasters.get)
        cells = [fmt(s["speed_rmse_mps"][k - 1], 4) for s in tracks.values()] + [fmt(forecasters[m], 4)]
        low = min(range(len(cells)), key=lambda j: float(cells[j]))
        cells[low] = f"**{cells[low]}**"
        rows.append([str(k), *cells, label(m)])
    return [
        text(
            "The aided filters' velocity against the forecasters' own: speed RMSE [m/s] at a few steps of the long "
            "outages, the best forecaster of the section on longer outages beside them, the lowest in bold. "
            + lowest_sentence(horizon, nav)
        ),
        table(["step", *[f"{track_label(t)} [m/s]" for t in tracks], "best forecaster [m/s]", "best forecaster"], rows),
    ]


def nees_cell(nees: float, low: float, high: float) -> str:
    """Return a track's mean NEES beside its 95 % bounds, in bold where it is inside them."""
    value = fmt(nees, 2)
    return f"{f'**{value}**' if low <= nees <= high else value} ({fmt(low, 2)} .. {fmt(high, 2)})"


def navigation_section(nav: dict | None, figures: dict[str, Path], horizon: dict | None = None) -> list[Block]:
    """Return the navigation section: every track's position error at each outage length, its NEES, the aided
    filters' speed RMSE against the forecasters' (`horizon`: horizon.json), the error against time and one outage
    in plan view."""
    blocks = [heading("Navigating through the outage")]
    if nav is None:
        return blocks + [text("No navigation scores (`reports/navigation.json`); the navigate stage writes them.")]
    tracks = nav["tracks"]
    blocks.append(
        text(
            "An EKF of the position (local NED at the last DVL epoch) and the body velocity through each long "
            "outage, started from the INS/DVL Kalman filter's solution. Unaided it is the INS alone; aided, each "
            "method's velocity updates it with that method's calibrated variance. The true DVL row is aided by the "
            "clean DVL vector: the floor that the attitude and the frames leave. Scored against the GT position "
            "over every outage, noise draw and (for a network) seed: the RMS horizontal error at the end of the "
            "outage, also in % of the distance travelled (the mean of each outage's ratio), the RMS over the "
            "outage, the velocity RMSE (3-D) and the mean NEES of the horizontal position with its chi-square "
            "95 % bounds: 2 degrees of freedom per independent outage, the rows counted as their effective number of "
            "outages (Kish's, as a variance scale's degrees of freedom are), since an outage's noise draws and seeds "
            "repeat its dynamics and are no independent runs of the filter; a NEES inside its bounds is in bold. "
            '"vs INS" and "vs MA" are the reductions of the final error against the INS alone and the MA-aided EKF. '
            "The NEES is of the position covariance calibrated on the fold's validation missions: each track's "
            "EKF runs through their long outages too, and its covariance at each step is scaled by their mean "
            "NEES there over 2, times the predictive factor nu / (nu - 2) of a mean of so few outages and, with two "
            "validation missions or more, times exp(tau^2 / n) for how much those n missions differ (tau^2 the "
            "variance of the log of their own mean NEES, less its sampling; the estimate is left as it was); the "
            "NEES before that calibration stands beside it."
            + (
                " Each aided filter's covariance is first scaled through the outage by its innovations' mean NIS "
                "over 3, at least 1 (navigate.adaptive)."
                if nav.get("adaptive")
                else ""
            )
        )
    )
    if nav.get("gt_clocks"):
        blocks.append(text(clock_text(nav["gt_clocks"])))
    rows = []
    for L in map(str, nav["outage_s"]):
        ins, ma = tracks.get("ins", {}).get(L), tracks.get("ma", {}).get(L)
        for m, s in tracks.items():
            cell = s[L]
            low, high = cell["nees_bounds"]
            rows.append(
                [
                    L,
                    track_label(m),
                    fmt(cell["final_m"], 2),
                    fmt(cell["final_pct"], 2),
                    fmt(cell["rms_m"], 2),
                    fmt(cell["velocity_rmse_mps"], 3),
                    nees_cell(cell["nees"], low, high),
                    fmt(cell["nees_raw"], 2) if "nees_raw" in cell else "-",
                    fmt(100 * (1 - cell["final_m"] / ins["final_m"]), 1) if ins else "-",
                    fmt(100 * (1 - cell["final_m"] / ma["final_m"]), 1) if ma else "-",
                ]
            )
    header = ["outage [s]", "track", "final [m]", "final [% of distance]", "RMS [m]", "velocity RMSE [m/s]"]
    header += ["NEES (95 % bounds)", "NEES before calibration", "vs INS [%]", "vs MA [%]"]
    blocks.append(table(header, rows))
    blocks += speed_blocks(horizon, nav)
    if "navigation" in figures:
        blocks.append(
            image(figures["navigation"], "RMS horizontal position error against the time since the last DVL.")
        )
    if "plan" in figures:
        blocks.append(image(figures["plan"], "One outage in plan view: GT, the INS alone and two aided EKFs."))
    return blocks
