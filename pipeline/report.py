"""DVC stage `report`: reports/report.md and report.html from the stage outputs, logged to the parent run."""

from pathlib import Path

import hydra

from stbeamsnet import tracking
from stbeamsnet.config import plain
from stbeamsnet.errors import one_line_errors
from stbeamsnet.io import read_json
from stbeamsnet.reporting.inputs import ReportPaths, provenance, read_inputs
from stbeamsnet.reporting.report import write_report


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
@one_line_errors
def main(cfg) -> None:
    params = plain(cfg)
    # The report sits beside metrics.json, its figures in paths.figures (beside the tune stage's).
    paths = ReportPaths.under(Path(cfg.paths.metrics).parent, Path(cfg.paths.figures))
    inputs = read_inputs(
        Path(cfg.paths.metrics),
        Path(cfg.paths.predictions),
        Path(cfg.paths.dataset),
        Path(cfg.paths.tuning),
        Path(cfg.paths.figures),
        Path(cfg.calibrate.out_json),
        params=params,
        provenance=provenance(params, tracking.git_commit()),
        horizon_path=Path(cfg.paths.horizon_metrics),
        navigation_path=Path(cfg.paths.navigation),
    )
    written = write_report(inputs, paths)
    mlflow_client, _, parent = tracking.pipeline_parent(
        cfg.mlflow.tracking_uri, cfg.mlflow.experiment, params, f"pipeline ({cfg.profile_name})"
    )
    for path in (paths.markdown, paths.html, paths.comparison):
        mlflow_client.log_artifact(parent, str(path), "report")
    figures = (
        paths.density_figure,
        paths.improvement_figure,
        paths.horizon_figure,
        paths.distance_figure,
        paths.reliability_figure,
        paths.navigation_figure,
        paths.plan_figure,
    )
    for figure in figures:
        if figure.exists():
            mlflow_client.log_artifact(parent, str(figure), "report/figures")
    mlflow_client.log_artifacts(parent, str(paths.traces), "report/figures/traces")
    mlflow_client.log_artifacts(parent, str(paths.plots), "report/plots")
    tracking.log_metrics(mlflow_client, parent, read_json(paths.comparison), prefix="report.")
    mlflow_client.set_terminated(parent)
    print(f"report: wrote {paths.markdown}, {paths.html} and {len(written) - 3} figures and plot files")


if __name__ == "__main__":
    main()
