"""DVC stage `simulate`: write the embedded default data, N missions in the raw-log layout."""

from pathlib import Path

import hydra

from stbeamsnet.config import to_dataclass
from stbeamsnet.data.sensors import write_missions
from stbeamsnet.data.simulate import SimConfig
from stbeamsnet.errors import one_line_errors


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
@one_line_errors
def main(cfg) -> None:
    sim = to_dataclass(SimConfig, cfg.simulate, "simulate")
    folders = write_missions(sim, seed=cfg.seed, out_dir=Path(cfg.paths.simulated))
    print(f"simulate: wrote {len(folders)} missions to {cfg.paths.simulated}")


if __name__ == "__main__":
    main()
