"""`make holdout`, after `make repro`: the frozen configuration scored, once, on simulated missions no choice has
seen (stbeamsnet/holdout.py). Rule: a new holdout.seed for every new configuration; never tune on it.

    python -m pipeline.holdout                     # params.yaml: the configuration `dvc repro` trained
    python -m pipeline.holdout holdout.seed=2042   # a new configuration, a new seed

Not a DVC stage: no choice may depend on it. It reads params.yaml, as the stages do, so the models it scores and
the settings it builds the hold-out with are the ones `dvc repro` ran; writes holdout.dir, holdout.out_json and
holdout.out_md.
"""

from pathlib import Path

import hydra
from omegaconf import OmegaConf

from stbeamsnet import tracking
from stbeamsnet.config import simulated_missions, to_dataclass
from stbeamsnet.data.dataset import DatasetConfig, OutageConfig
from stbeamsnet.data.ingest import IngestConfig
from stbeamsnet.data.simulate import SimConfig
from stbeamsnet.errors import ConfigError, one_line_errors
from stbeamsnet.holdout import Development, HoldoutConfig, run_holdout
from stbeamsnet.names import label, track_label
from stbeamsnet.navigation.outages import NavigateConfig


@hydra.main(config_path="..", config_name="params", version_base="1.3")
@one_line_errors
def main(cfg) -> None:
    if OmegaConf.select(cfg, "holdout") is None:
        raise ConfigError(
            "holdout: no such section in params.yaml; compose it from conf/ (python -m stbeamsnet.config)"
        )
    holdout = to_dataclass(HoldoutConfig, cfg.holdout, "holdout")
    if not simulated_missions(cfg.data.raw_dir, cfg.paths.simulated):
        raise ConfigError(
            f"data.raw_dir={cfg.data.raw_dir} is not the simulator's folder ({cfg.paths.simulated}): the models learnt "
            "other sensors than the simulated hold-out's"
        )
    dev = Development(
        seed=cfg.seed,
        dataset_dir=Path(cfg.paths.dataset),
        models_dir=Path(cfg.paths.models),
        folds=tuple(cfg.split.test_missions),
        seeds=tuple(cfg.train.seeds),
        paper_seeds=tuple(cfg.paper_setup.seeds),
        metrics=Path(cfg.paths.metrics),
        horizon_metrics=Path(cfg.paths.horizon_metrics),
        navigation=Path(cfg.paths.navigation),
        validation_dir=Path(cfg.paths.fold_metrics),
        ingested_dir=Path(cfg.paths.ingested),
    )
    result = run_holdout(
        holdout,
        dev,
        to_dataclass(SimConfig, cfg.simulate, "simulate"),
        to_dataclass(IngestConfig, cfg.ingest, "ingest"),
        to_dataclass(DatasetConfig, cfg.dataset, "dataset"),
        to_dataclass(OutageConfig, cfg.outage, "outage"),
        draws=cfg.evaluate.noise_draws,
        resamples=cfg.evaluate.bootstrap,
        commit=tracking.git_commit(),
        threads=cfg.train.threads,
        progress=True,
        max_s=cfg.horizon.max_s,
        navigate=to_dataclass(NavigateConfig, cfg.navigate, "navigate"),
    )
    print(f"holdout: {', '.join(result['missions'])} of holdout.seed={holdout.seed}, never seen by a choice")
    for method, m in result["methods"].items():
        across = m.get("across_missions")
        line = f"holdout: {label(method):26s} rmse {m['rmse']:.4f} m/s, {m['vs_ma_pct']:+.1f} % vs MA"
        if across:
            line += f", better than MA on {across['better']} of {across['missions']} missions"
        print(line)
    horizon = result["horizon"]
    last = horizon["steps"][-1]
    for method, m in horizon["methods"].items():
        print(f"holdout: {label(method):26s} {horizon['outages']} outages, at {last} s rmse {m['rmse'][-1]:.3f} m/s")
    nav = result["navigation"]
    longest = str(nav["outage_s"][-1])
    for track, m in nav["tracks"].items():
        print(f"holdout: {track_label(track):32s} EKF horizontal error after {longest} s {m[longest]['final_m']:.1f} m")
    print(f"holdout: wrote {holdout.out_json} and {holdout.out_md}")


if __name__ == "__main__":
    main()
