"""DVC stage `ingest`: validate the raw missions in `data.raw_dir`, write canonical Parquet tables."""

from pathlib import Path

import hydra

from stbeamsnet.config import to_dataclass
from stbeamsnet.data.ingest import IngestConfig, ignored, ingest
from stbeamsnet.data.layout import Layout
from stbeamsnet.data.validity import invalid_summary
from stbeamsnet.errors import one_line_errors


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
@one_line_errors
def main(cfg) -> None:
    notes = []
    cfg_ingest = to_dataclass(IngestConfig, cfg.ingest, "ingest")
    layout = to_dataclass(Layout, cfg.layout, "layout")
    invalid = ingest(Path(cfg.data.raw_dir), Path(cfg.paths.ingested), cfg_ingest, notes, layout)
    for note in notes:
        print(f"ingest: {note}")
    print(f"ingest: {len(invalid)} missions from {cfg.data.raw_dir} (layout {layout.name}) to {cfg.paths.ingested}")
    print(f"ingest: invalid DVL epochs per mission, masked as outages: {invalid_summary(invalid)}")
    extra = ignored(Path(cfg.data.raw_dir), layout)
    if extra:
        print(f"ingest: columns not read (not in the layout): {extra}")


if __name__ == "__main__":
    main()
