"""DVC stage `dataset`: unit-under-test noise per beam, the outage scenario, the sample windows."""

from pathlib import Path

import hydra

from stbeamsnet.config import to_dataclass
from stbeamsnet.data.dataset import DatasetConfig, OutageConfig, make_dataset
from stbeamsnet.data.levelling import label
from stbeamsnet.errors import one_line_errors


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
@one_line_errors
def main(cfg) -> None:
    summary = make_dataset(
        Path(cfg.paths.ingested),
        Path(cfg.paths.dataset),
        to_dataclass(DatasetConfig, cfg.dataset, "dataset"),
        to_dataclass(OutageConfig, cfg.outage, "outage"),
        seed=cfg.seed,
        window=cfg.ingest.window,
        imu_rate_hz=cfg.ingest.imu_rate_hz,
    )
    print(
        f"dataset: {summary['n_samples']} samples, {summary['n_outage']} outage epochs, "
        f"{len(summary['missions'])} missions"
    )
    fast = [f"{m['mission']} {m['dvl_phases']}" for m in summary["missions"] if "dvl_phases" in m]
    if fast:
        print(f"dataset: DVLs at m times the model's rate, forecast at their own as m phases: {', '.join(fast)}")
    ranked = sorted(summary["levelling_axes_error"].values())
    how = (
        f"the choice of every mission's others; squared error of the DVL change over all {ranked[0]:.1f}, "
        f"the next pattern {ranked[1]:.1f}"
        if ranked
        else "given"
    )
    print(f"dataset: levelled acceleration with the IMU axes' signs {label(summary['levelling_axes'])} ({how})")
    print(
        "dataset: invalid DVL epochs / dropped windows / dropped outage epochs per mission: "
        + ", ".join(
            f"{m['mission']} {m['invalid_epochs']}/{m['dropped_samples']}/{m['dropped_outage_epochs']}"
            for m in summary["missions"]
        )
    )


if __name__ == "__main__":
    main()
