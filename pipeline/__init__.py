"""The pipeline's stages, one module each: `python -m pipeline.<stage>` (dvc.yaml runs them)."""
import logging


class _NoAdverts(logging.Filter):
    """Drops Lightning's per-Trainer advert for its hosted logger; every other record passes."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "litlogger" not in record.getMessage()


# Lightning logs through whichever of the two rank-zero loggers it set last.
for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero"):
    logging.getLogger(name).addFilter(_NoAdverts())
