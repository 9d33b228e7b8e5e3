"""DVC stage `evaluate`: reports/metrics.json (with the CIs and tests) and each fold's predictions table from
every fold x seed's forecasts, reports/horizon.json from their long-outage forecasts, logged to the parent run."""

from pathlib import Path

import hydra

from stbeamsnet import tracking
from stbeamsnet.config import plain, simulated_missions, to_dataclass
from stbeamsnet.errors import one_line_errors
from stbeamsnet.evaluation.evaluate import EvaluateConfig, evaluate, evaluate_horizon, validation_lines


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
@one_line_errors
def main(cfg) -> None:
    tracking.check_reachable(tracking.tracking_uri(cfg.mlflow.tracking_uri))
    scoring = to_dataclass(EvaluateConfig, cfg.evaluate, "evaluate")
    folds, seeds, paper_seeds = list(cfg.split.test_missions), list(cfg.train.seeds), list(cfg.paper_setup.seeds)
    metrics = evaluate(
        Path(cfg.paths.forecasts),
        folds,
        seeds,
        paper_seeds,
        scoring,
        cfg.seed,
        Path(cfg.paths.metrics),
        Path(cfg.paths.predictions),
        Path(cfg.paths.fold_metrics),
    )
    # The navigation-frame position error is meaningful only where the GT attitude is exact.
    horizon = evaluate_horizon(
        Path(cfg.paths.horizon),
        folds,
        seeds,
        paper_seeds,
        Path(cfg.paths.horizon_metrics),
        nav_frame=simulated_missions(cfg.data.raw_dir, cfg.paths.simulated),
    )
    mlflow_client, _, parent = tracking.pipeline_parent(
        cfg.mlflow.tracking_uri, cfg.mlflow.experiment, plain(cfg), f"pipeline ({cfg.profile_name})"
    )
    tracking.log_metrics(mlflow_client, parent, metrics["overall"], prefix="overall.")
    tracking.log_curves(mlflow_client, parent, horizon, prefix="horizon.")
    mlflow_client.log_artifact(parent, cfg.paths.metrics)
    mlflow_client.log_artifact(parent, cfg.paths.horizon_metrics)
    mlflow_client.set_terminated(parent)
    for method, m in metrics["verdict"]["overall"].items():
        low, high = m["vs_ma_ci"]
        print(
            f"evaluate: {method:18s} rmse {m['rmse']:.4f} m/s, {m['vs_ma_pct']:+.1f} % vs MA "
            f"(95 % CI {low:+.1f} .. {high:+.1f}), {m['x_oracle']:.2f} x oracle"
        )
    for line in validation_lines(metrics["validation"]):
        print(f"evaluate: {line}")
    print(f"evaluate: {horizon['outages']} outages of {cfg.horizon.max_s} s in {cfg.paths.horizon_metrics}")


if __name__ == "__main__":
    main()
