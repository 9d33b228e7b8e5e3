"""DVC stage `split`: leave-one-mission-out folds and each fold's normalisation statistics."""

from pathlib import Path

import hydra

from stbeamsnet.data.split import make_split
from stbeamsnet.errors import one_line_errors


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
@one_line_errors
def main(cfg) -> None:
    folds = make_split(
        Path(cfg.paths.dataset),
        Path(cfg.paths.split),
        list(cfg.split.test_missions),
        cfg.split.n_val,
        train_on=cfg.dataset.train_on,
    )
    print(f"split: {len(folds)} folds to {cfg.paths.split}")


if __name__ == "__main__":
    main()
