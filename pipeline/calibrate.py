"""Compare simulated missions with real logs on the statistics the simulator is calibrated to.

    python -m pipeline.calibrate                                  # simulate the current config, compare
    python -m pipeline.calibrate simulate.sway_per_yaw_rate_m=3.0 # try a parameter
    python -m pipeline.calibrate calibrate.sim_dir=data/raw       # compare an existing folder
    python -m pipeline.calibrate calibrate.real_dir=/my/logs      # calibrate to another vehicle

Writes calibrate.out_json and calibrate.out_md and prints the Markdown table.
"""

import tempfile
from pathlib import Path

import hydra
from omegaconf import OmegaConf

from stbeamsnet.config import to_dataclass
from stbeamsnet.data.calibrate import CalibrateConfig, folder_stats, report
from stbeamsnet.data.ingest import IngestConfig
from stbeamsnet.data.sensors import write_missions
from stbeamsnet.data.simulate import SimConfig
from stbeamsnet.errors import one_line_errors
from stbeamsnet.io import atomic_file, write_json


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
@one_line_errors
def main(cfg) -> None:
    cal = to_dataclass(CalibrateConfig, OmegaConf.select(cfg, "calibrate", default={}), "calibrate")
    ingest = to_dataclass(IngestConfig, cfg.ingest, "ingest")
    real = folder_stats(Path(cal.real_dir), ingest)
    if cal.sim_dir is None:
        sim_cfg = to_dataclass(SimConfig, cfg.simulate, "simulate")
        with tempfile.TemporaryDirectory() as tmp:
            write_missions(sim_cfg, seed=cfg.seed, out_dir=Path(tmp) / "raw")
            sim = folder_stats(Path(tmp) / "raw", ingest)
        sim_dir = f"simulate (seed {cfg.seed}, {sim_cfg.n_missions} x {sim_cfg.duration_s:g} s)"
    else:
        sim, sim_dir = folder_stats(Path(cal.sim_dir), ingest), cal.sim_dir
    data, markdown = report(real, sim, cal.real_dir, sim_dir)
    write_json(Path(cal.out_json), data)
    with atomic_file(Path(cal.out_md)) as f:
        f.write(markdown)
    print(markdown, end="")
    print(
        f"calibrate: {data['inside']} of {data['n_stats']} statistics inside the real range; "
        f"wrote {cal.out_json} and {cal.out_md}"
    )


if __name__ == "__main__":
    main()
