"""DVC stage `navigate`: reports/navigation.json, the vehicle's position through each test mission's long outages
with the EKF aided by each method (or by nothing), scored against the GT position; logged to the parent run."""

from pathlib import Path

import hydra

from stbeamsnet import tracking
from stbeamsnet.config import plain, to_dataclass
from stbeamsnet.data.samples import load
from stbeamsnet.errors import one_line_errors
from stbeamsnet.io import write_json
from stbeamsnet.names import track_label
from stbeamsnet.navigation.outages import NavigateConfig, check_navigate, navigation


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
@one_line_errors
def main(cfg) -> None:
    tracking.check_reachable(tracking.tracking_uri(cfg.mlflow.tracking_uri))
    nav = to_dataclass(NavigateConfig, cfg.navigate, "navigate")
    check_navigate(nav, cfg.horizon.max_s)
    out = navigation(
        Path(cfg.paths.horizon),
        Path(cfg.paths.fold_metrics),
        Path(cfg.paths.ingested),
        load(Path(cfg.paths.dataset) / "samples.npz"),
        list(cfg.split.test_missions),
        list(cfg.train.seeds),
        list(cfg.paper_setup.seeds),
        nav,
    )
    write_json(Path(cfg.paths.navigation), out)
    mlflow_client, _, parent = tracking.pipeline_parent(
        cfg.mlflow.tracking_uri, cfg.mlflow.experiment, plain(cfg), f"pipeline ({cfg.profile_name})"
    )
    scores = {t: {L: {k: v for k, v in s[L].items() if k != "nees_bounds"} for L in map(str, nav.outage_s)}
              for t, s in out["tracks"].items()}  # fmt: skip
    tracking.log_metrics(mlflow_client, parent, scores, prefix="navigate.")
    curves = {
        t: {"position_rms_m": s["curve_m"], "speed_rmse_mps": s["speed_rmse_mps"]} for t, s in out["tracks"].items()
    }
    tracking.log_curves(mlflow_client, parent, {"steps": out["steps"], "methods": curves}, prefix="navigate.")
    mlflow_client.log_artifact(parent, cfg.paths.navigation)
    mlflow_client.set_terminated(parent)
    if out["gt_position_swapped"]:
        print(
            "navigate: GT latitude and longitude read the other way round than labelled (the GT velocity's way) in "
            + ", ".join(out["gt_position_swapped"])
        )
    for fold, clock in out["gt_clocks"].items():
        misfit = clock["dvl_misfit_mps"]
        print(
            f"navigate: {fold}: GT attitude read {clock['attitude_s']:+.1f} s, position {clock['position_s']:+.1f} s "
            f"from the DVL's clock (DVL misfit to the GT velocity {misfit['as_read']:.3f} m/s, "
            f"{misfit['as_stamped']:.3f} as stamped)"
        )
    last = str(nav.outage_s[-1])
    for track, s in out["tracks"].items():
        low, high = s[last]["nees_bounds"]
        print(
            f"navigate: {track_label(track) + ':':32s}"
            + ", ".join(f"{L} s {s[str(L)]['final_m']:.2f} m ({s[str(L)]['final_pct']:.1f} %)" for L in nav.outage_s)
            + f", NEES at {last} s {s[last]['nees']:.2f} ({low:.2f} .. {high:.2f})"
        )


if __name__ == "__main__":
    main()
