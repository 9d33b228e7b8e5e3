"""The real logs end to end through the documented `dvc exp run`, one trajectory's DVL having lost bottom lock
for 20 s: masked, never scored, the raw logs untouched."""

import json
import shutil

import pandas as pd
import pytest
import yaml

from stbeamsnet.evaluation.forecasts import table_metrics
from test_pipeline import REAL, dvc, make_project

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not REAL.is_dir(), reason="the real Snapir logs (../shared/data/snapir-akit) are not here"),
]
SPAN_S = 200.0  # the first 200 s of each real mission: the whole pipeline in half the time of the 400 s logs
BLANK = range(100, 120)  # DVL rows (= epochs) 100 .. 119: 20 s at 1 Hz
DROPPED = 6  # scheduled outage epochs (k mod 4 = 0) blank or with a blank past: 100, 104, ..., 120


def first_lines(src, dest, span_s: float = SPAN_S) -> list[str]:
    """Return and write to dest the header and the rows of a real log up to span_s seconds."""
    lines = src.read_text().splitlines()
    kept = [lines[0]] + [row for row in lines[1:] if float(row.split(",")[0]) <= span_s]
    dest.write_text("\n".join(kept) + "\n")
    return kept


def test_real_logs_with_a_dvl_dropout_run_through_the_documented_dvc_exp_run(tmp_path):
    raw = tmp_path / "real"
    before = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in REAL.glob("Trajectory[123]/*.csv")}
    for k in (1, 2, 3):  # Trajectory2 is a test mission of profile=tiny
        (raw / f"Trajectory{k}").mkdir(parents=True)
        for kind in ("IMU", "DVL", "GT"):
            name = f"{kind}_trajectory{k}.csv"
            first_lines(REAL / f"Trajectory{k}" / name, raw / f"Trajectory{k}" / name)
    two = raw / "Trajectory2"
    lines = (two / "DVL_trajectory2.csv").read_text().splitlines()
    for r in BLANK:  # what an RDI DVL reports without bottom lock: its -32768 mm/s sentinel, in m/s
        lines[r + 1] = lines[r + 1].split(",")[0] + ",-32.768,-32.768,-32.768"
    (two / "DVL_trajectory2.csv").write_text("\n".join(lines) + "\n")
    t_blank = {round(float(lines[r + 1].split(",")[0]), 6) for r in BLANK}
    t_after = round(float(lines[BLANK[-1] + 2].split(",")[0]), 6)  # epoch 120: its 3 past vectors are blank

    project = make_project(tmp_path / "project", [])
    # README's command; -S recomposes params.yaml from conf/, so the profile is named with it.
    # One training seed: the masking is the same for every seed, and each seed is one more run per fold.
    log = dvc(
        project,
        "exp",
        "run",
        *("-S", "profile=tiny", "-S", f"data.raw_dir={raw}", "-S", "train.threads=1", "-S", "train.seeds=[42]"),
        *("-S", "split.test_missions=[Trajectory2]", "-S", "tune.fold=Trajectory2"),  # the dropout's fold alone
    )
    for stage in ("simulate", "ingest", "train", "evaluate", "tune"):
        assert f"Running stage '{stage}'" in log
    assert "Running stage 'report'" in log
    params = yaml.safe_load((project / "params.yaml").read_text())
    assert params["profile_name"] == "tiny" and params["data"]["raw_dir"] == str(raw)
    assert (
        "ingest: invalid DVL epochs per mission, masked as outages: "
        "Trajectory1 0; Trajectory2 20 (sentinel 20); Trajectory3 0" in log
    )

    summary = json.loads((project / "data/dataset/summary.json").read_text())
    assert [m["mission"] for m in summary["missions"]] == ["Trajectory1", "Trajectory2", "Trajectory3"]
    assert all(m["epochs"] == 199 for m in summary["missions"])  # DVL rows up to 200 s, less epoch 0
    two_summary = summary["missions"][1]
    assert two_summary["invalid_epochs"] == 20 and two_summary["invalid_by_check"]["sentinel"] == 20
    assert two_summary["dropped_samples"] == 23 and two_summary["dropped_outage_epochs"] == DROPPED
    assert [summary["missions"][k]["invalid_epochs"] for k in (0, 2)] == [0, 0]

    # The test mission's scored epochs: none blank, none whose past is blank; the metrics are those of them.
    scored = pd.read_csv(project / "reports/predictions/Trajectory2.csv")
    assert not (set(scored["t_s"].round(6)) & (t_blank | {t_after}))
    # The outage epochs of a clean mission of the same 199-epoch length (Trajectory1), less the dropped ones.
    assert len(scored) == summary["missions"][0]["outage_epochs"] - DROPPED
    metrics = json.loads((project / "reports/metrics.json").read_text())
    assert sorted(metrics["folds"]) == ["Trajectory2"]
    # The clean real DVL is the target: MA's error on it is that of the real README's range and noise.
    assert 0.03 < metrics["overall"]["ma"]["rmse"] < 0.3
    # The predictions file is the paper's protocol, to its CSV's 1e-6 m/s (the ensemble's mean is rounded twice).
    for method, values in table_metrics(scored).items():
        assert metrics["paper_protocol"]["folds"]["Trajectory2"][method]["rmse"] == pytest.approx(
            values["rmse"], rel=1e-6
        )
    # Every seed's forecasts under every noise draw, and its long outages, skip the blanked epochs too.
    for name in ("forecasts", "horizon"):
        files = sorted((project / "reports" / name / "Trajectory2").glob("*.csv"))
        validation = [f.name for f in files if f.name.endswith(".validation.csv")]  # the validation missions'
        assert validation == (["paper_seed42.validation.csv", "seed42.validation.csv"] if name == "horizon" else [])
        files = [f for f in files if f.name not in validation]
        assert len(files) == 2  # seed 42, the paper setup's 42
        for f in files:
            assert not (set(pd.read_csv(f)["t_s"].round(6)) & t_blank), f

    report = (project / "reports/report.md").read_text()
    shutil.copy(project / "reports/report.md", tmp_path / "report.md")  # for a reader of a failed run
    assert report.startswith(
        f"# ST-BeamsNet: forecasts during complete DVL outages (tiny profile, missions from {raw})\n"
    )
    assert f"{metrics['overall']['ma']['rmse']:.4f}" in report
    assert f"| Trajectory2 | 20 | sentinel 20 | 23 | {DROPPED} |" in report
    (name,) = dvc(project, "exp", "list", "--name-only").split()  # DVC recorded the one experiment
    shown = dvc(project, "exp", "show", "--csv")
    assert name in shown and str(raw) in shown
    assert {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in REAL.glob("Trajectory[123]/*.csv")} == before
