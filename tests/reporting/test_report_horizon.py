"""The report's noise floor, long-outage and cost sections, from outputs written the way the pipeline writes them."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_report import FOLDS, METHOD_ROWS, make_inputs, md_tables

from stbeamsnet.evaluation.evaluate import evaluate_horizon
from stbeamsnet.reporting.inputs import ReportPaths, read_inputs
from stbeamsnet.reporting.numbers import fmt, gain
from stbeamsnet.reporting.report import write_report
from stbeamsnet.reporting.spread import lowest_per_step, nees_cell, speed_blocks

STEPS = 30
GROWTH = {"st_beamsnet": 0.004, "ma": 0.006, "oracle": 0.0}  # speed error added per step [m/s]


def read_metrics(root: Path) -> dict:
    """Return the metrics.json that make_inputs had the evaluate stage write (the oracle among its methods)."""
    return json.loads((root / "reports/metrics.json").read_text())


def write_horizon(root: Path, nav_frame: bool) -> dict:
    """Write each fold's long-outage forecasts (two outages of STEPS epochs) and horizon.json; return it."""
    folder = root / "reports/horizon"
    folder.mkdir(parents=True, exist_ok=True)
    for i, fold in enumerate(FOLDS):
        rng = np.random.default_rng(i)
        n = 2 * STEPS
        step = np.tile(np.arange(1, STEPS + 1), 2)
        table = {
            "mission": [fold] * n,
            "outage": np.repeat([0, 1], STEPS),
            "step": step,
            "t_s": np.arange(n) + 1.0,
            "dt_s": np.full(n, 1.0),
            "gt_roll": np.zeros(n),
            "gt_pitch": np.zeros(n),
            "gt_yaw": rng.uniform(-3, 3, n),
            "vx_true": np.full(n, 1.5),
            "vy_true": np.zeros(n),
            "vz_true": np.zeros(n),
        }
        for m, growth in GROWTH.items():
            table.update(
                {
                    f"{m}_vx": 1.5 + growth * step + rng.normal(scale=0.02, size=n),
                    f"{m}_vy": rng.normal(scale=0.02, size=n),
                    f"{m}_vz": np.zeros(n),
                }
            )
        (folder / fold).mkdir(exist_ok=True)
        pd.DataFrame(table).to_csv(folder / fold / "seed0.csv", index=False, float_format="%.6f")
    return evaluate_horizon(folder, list(FOLDS), [0], [], root / "reports/horizon.json", nav_frame=nav_frame)


def run_report(root: Path) -> ReportPaths:
    inputs = read_inputs(
        root / "reports/metrics.json",
        root / "reports/predictions",
        root / "data/dataset",
        root / "reports/tuning",
        root / "reports/figures",
        root / "reports/calibration.json",
        params={"profile_name": "tiny", "seed": 42},
        horizon_path=root / "reports/horizon.json",
    )
    paths = ReportPaths.under(root / "reports", root / "reports/figures")
    write_report(inputs, paths)
    return paths


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = make_inputs(tmp_path_factory.mktemp("horizon"))
    metrics = read_metrics(root)
    horizon = write_horizon(root, nav_frame=True)
    paths = run_report(root)
    return root, paths, metrics, horizon, paths.markdown.read_text()


def test_noise_floor_gives_each_rmse_as_a_multiple_of_the_oracles(report):
    _, paths, metrics, _, md = report
    o = metrics["overall"]
    (rows,) = md_tables(md)["Noise floor: how much is left to gain"]
    names = METHOD_ROWS
    assert [r["method"] for r in rows] == list(names)
    for row in rows:
        m = names[row["method"]]
        assert row["RMSE [m/s]"] == f"{o[m]['rmse']:.4f}"
        assert row["x oracle"] == f"{o[m]['rmse'] / o['oracle']['rmse']:.2f}"
        assert row["vs MA [%]"] == fmt(gain(o[m]["rmse"], o["ma"]["rmse"], False), 1)
    assert o["st_beamsnet"]["rmse"] / o["oracle"]["rmse"] > 1  # the floor is below every method here
    assert f"Noise floor (oracle): RMSE {o['oracle']['rmse']:.4f} m/s" in md
    # The oracle is the floor, not a competitor: the best real method is in bold, the oracle never.
    line = next(line for line in md.splitlines() if line.startswith("| RMSE [m/s]"))
    assert f"**{o['st_beamsnet_ens']['rmse']:.4f}**" in line and f"**{o['oracle']['rmse']:.4f}**" not in line
    comparison = json.loads(paths.comparison.read_text())
    assert comparison["rmse_over_oracle"]["ma"] == pytest.approx(o["ma"]["rmse"] / o["oracle"]["rmse"])
    assert "oracle" not in comparison["rmse_over_oracle"]


def test_horizon_table_and_figure_agree_with_horizon_json(report):
    root, paths, _, horizon, md = report
    (rows,) = md_tables(md)["Longer outages: error against the outage horizon"]
    assert [r["step"] for r in rows] == [str(s) for s in range(1, STEPS + 1)]
    for i, row in enumerate(rows):
        for label, m in (("ST-BeamsNet", "st_beamsnet"), ("MA", "ma"), ("oracle", "oracle")):
            assert row[f"{label} RMSE [m/s]"] == f"{horizon['methods'][m]['rmse'][i]:.4f}"
    # The error grows with the horizon for the forecasters and stays at the floor for the oracle.
    assert horizon["methods"]["ma"]["rmse"][-1] > 5 * horizon["methods"]["ma"]["rmse"][0]
    assert horizon["methods"]["oracle"]["rmse"][-1] < 0.05 and horizon["outages"] == 4
    assert paths.horizon_figure.exists() and "](figures/horizon_rmse.png)" in md
    csv = pd.read_csv(paths.plots / "horizon_rmse.csv")
    np.testing.assert_allclose(csv["ma"], horizon["methods"]["ma"]["rmse"], atol=1e-6)
    assert csv["horizon_s"].tolist() == list(range(1, STEPS + 1))


def test_the_curves_legend_lies_beside_the_panels_and_names_every_method_once(monkeypatch, tmp_path):
    import stbeamsnet.plots as plots

    drawn = []
    monkeypatch.setattr(plots, "save", lambda fig, path: drawn.append(fig) or path)  # the figure, not its PNG
    x = np.arange(1, 61)
    first = {f"m{i}": (0.05 + 0.01 * i) * np.sqrt(x) for i in range(11)}  # as many methods as the report has
    second = {"m0": first["m0"], "only_here": 2 * first["m0"]}
    labels = {m: m.upper() for m in [*first, *second]}
    plots.curves_figure(x, [("a", first), ("b", second)], labels, "s", "title", tmp_path / "f.png", reference="m3")
    (fig,) = drawn
    fig.canvas.draw()
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == [*(m.upper() for m in first), "ONLY_HERE"]
    box = legend.get_window_extent()
    assert not any(box.overlaps(ax.get_window_extent()) for ax in fig.axes)  # no curve is hidden behind it


def test_cost_table_gives_distance_and_position_errors_at_outage_lengths(report):
    _, paths, _, horizon, md = report
    (rows,) = md_tables(md)["What the error costs: distance through an outage"]
    assert [r["outage length [s]"] for r in rows] == ["1", "2", "5", "10", "15", "20", "30"]
    for row in rows:
        i = int(row["outage length [s]"]) - 1
        for label, m in (("ST-BeamsNet", "st_beamsnet"), ("MA", "ma")):
            assert row[f"{label} distance [m]"] == f"{horizon['methods'][m]['distance_rms_m'][i]:.2f}"
            assert row[f"{label} position [m]"] == f"{horizon['methods'][m]['position_rms_m'][i]:.2f}"
    # MA's speed error grows 0.006 m/s per step: after 30 s it has lost about 0.006 * 30 * 31 / 2 = 2.8 m.
    assert horizon["methods"]["ma"]["distance_rms_m"][-1] == pytest.approx(0.006 * 30 * 31 / 2, rel=0.05)
    assert paths.distance_figure.exists() and "](figures/outage_distance.png)" in md
    comparison = json.loads(paths.comparison.read_text())
    assert comparison["longest_outage"]["length_s"] == STEPS
    assert comparison["longest_outage"]["ma"]["distance_rms_m"] == horizon["methods"]["ma"]["distance_rms_m"][-1]


def test_real_logs_get_no_position_error_and_no_horizon_is_said(tmp_path):
    root = make_inputs(tmp_path)
    write_horizon(root, nav_frame=False)
    md = run_report(root).markdown.read_text()
    (rows,) = md_tables(md)["What the error costs: distance through an outage"]
    assert not any("position" in k for k in rows[0]) and "no navigation-frame position error" in md
    (root / "reports/horizon.json").unlink()
    md = run_report(root).markdown.read_text()
    assert "No long-outage evaluation (`reports/horizon.json`)" in md
    assert "Noise floor: how much is left to gain" in md


def test_the_lowest_speed_rmse_per_step_counts_the_aided_filters_and_names_the_steps_lost():
    horizon = {
        "methods": {
            "st_beamsnet": {"rmse": [0.05, 0.09, 0.20, 0.30, 0.40, 0.45]},
            "ma": {"rmse": [0.08, 0.08, 0.10, 0.35, 0.39, 0.41]},
            "oracle": {"rmse": [0.01] * 6},  # the floor, never the lowest
        }
    }
    nav = {
        "steps": [1, 2, 3, 4, 5, 6],
        "tracks": {
            "st_beamsnet": {"speed_rmse_mps": [0.06, 0.10, 0.15, 0.25, 0.41, 0.42]},
            "ins": {"speed_rmse_mps": [0.07, 0.07, 0.30, 0.40, 0.50, 0.60]},
            "dvl": {"speed_rmse_mps": [0.001] * 6},  # the floor, never the lowest
        },
    }
    lowest = lowest_per_step(horizon, nav)
    assert lowest == [
        ("ST-BeamsNet", True),
        ("INS only", False),
        ("MA", False),
        ("ST-BeamsNet-aided", True),
        ("MA", False),
        ("MA", False),
    ]
    said = speed_blocks(horizon, nav)[0].text
    assert "at 2 of the 6 steps; the others: 2 (INS only), 3 (MA), 5-6 (MA)." in said


def test_a_nees_inside_its_bounds_is_bold_and_one_outside_is_not():
    assert nees_cell(2.43, 1.59, 2.46) == "**2.43** (1.59 .. 2.46)"
    assert nees_cell(1.59, 1.59, 2.46).startswith("**1.59**")  # the bounds belong to the interval
    assert nees_cell(3.08, 1.51, 2.56) == "3.08 (1.51 .. 2.56)"
    assert nees_cell(1.42, 1.50, 2.57) == "1.42 (1.50 .. 2.57)"  # below them (the filter too unsure) is outside too
