"""A real trajectory whose DVL lost bottom lock for 20 s, end to end through `dvc exp run`: masked, never scored."""

import json
import shutil

import pandas as pd
import pytest

from stbeamsnet.evaluation.forecasts import table_metrics
from test_pipeline import REAL, dvc, make_project

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not REAL.is_dir(), reason="the real Snapir logs (../shared/data/snapir-akit) are not here"),
]
BLANK = range(100, 120)  # DVL rows (= epochs) 100 .. 119: 20 s at 1 Hz


def test_a_dvl_dropout_is_masked_in_the_data_summary_and_excluded_from_the_metrics(tmp_path):
    raw = tmp_path / "real"
    raw.mkdir()
    for k in (1, 2):  # links, not copies: the real logs stay where they are
        (raw / f"Trajectory{k}").symlink_to(REAL / f"Trajectory{k}")
    three = raw / "Trajectory3"
    three.mkdir()
    for kind in ("IMU", "GT"):
        (three / f"{kind}_trajectory3.csv").symlink_to(REAL / "Trajectory3" / f"{kind}_trajectory3.csv")
    real_dvl = REAL / "Trajectory3" / "DVL_trajectory3.csv"
    before = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in (REAL / "Trajectory3").glob("*.csv")}
    lines = real_dvl.read_text().splitlines()
    for r in BLANK:  # what an RDI DVL reports without bottom lock: its -32768 mm/s sentinel, in m/s
        lines[r + 1] = lines[r + 1].split(",")[0] + ",-32.768,-32.768,-32.768"
    (three / "DVL_trajectory3.csv").write_text("\n".join(lines) + "\n")
    t_blank = {round(float(lines[r + 1].split(",")[0]), 6) for r in BLANK}
    t_after = round(float(lines[BLANK[-1] + 2].split(",")[0]), 6)  # epoch 120: its 3 past vectors are blank

    project = make_project(tmp_path / "project", [])
    log = dvc(project, "exp", "run", "-S", "profile=tiny", "-S", f"data.raw_dir={raw}", "-S", "train.threads=1")
    assert (
        "ingest: invalid DVL epochs per mission, masked as outages: "
        "Trajectory1 0; Trajectory2 0; Trajectory3 20 (sentinel 20)" in log
    )

    summary = json.loads((project / "data/dataset/summary.json").read_text())
    three_summary = summary["missions"][2]
    assert three_summary["invalid_epochs"] == 20 and three_summary["invalid_by_check"]["sentinel"] == 20
    assert three_summary["dropped_samples"] == 23 and three_summary["dropped_outage_epochs"] == 6
    assert [m["invalid_epochs"] for m in summary["missions"][:2]] == [0, 0]

    # The test mission's scored epochs: none blank, none whose past is blank; the metrics are those of them.
    scored = pd.read_csv(project / "reports/predictions/Trajectory3.csv")
    assert not (set(scored["t_s"].round(6)) & (t_blank | {t_after}))
    clean = pd.read_csv(project / "reports/predictions/Trajectory1.csv")
    assert len(scored) == len(clean) - 6  # the same 399-epoch length: 6 scheduled outage epochs dropped
    metrics = json.loads((project / "reports/metrics.json").read_text())
    # The predictions file is the paper's protocol, to its CSV's 1e-6 m/s (the ensemble's mean is rounded twice).
    for method, values in table_metrics(scored).items():
        assert metrics["paper_protocol"]["folds"]["Trajectory3"][method]["rmse"] == pytest.approx(
            values["rmse"], rel=1e-6
        )
    # Every seed's forecasts under every noise draw, and its long outages, skip the blanked epochs too.
    for name in ("forecasts", "horizon"):
        files = sorted((project / "reports" / name / "Trajectory3").glob("*.csv"))
        assert len(files) == 3  # seeds 42 and 43, the paper setup's 42
        for f in files:
            assert not (set(pd.read_csv(f)["t_s"].round(6)) & t_blank), f

    report = (project / "reports/report.md").read_text()
    assert "| Trajectory3 | 20 | sentinel 20 | 23 | 6 |" in report
    shutil.copy(project / "reports/report.md", tmp_path / "report.md")  # for a reader of a failed run
    assert {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in (REAL / "Trajectory3").glob("*.csv")} == before
