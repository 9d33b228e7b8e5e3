"""Configuration: the Hydra tree in conf/, its composition into params.yaml, typed views of it.

`conf/` is the one source of truth. DVC runs every stage on `params.yaml` (its composition, which
`dvc exp run -S key=value` rewrites), a user runs a stage on `conf/` directly; `python -m
stbeamsnet.config` writes params.yaml and `--check` fails when the two disagree.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import typing
from pathlib import Path

import yaml
from omegaconf import DictConfig, OmegaConf

from stbeamsnet.errors import ConfigError

PARAMS_FILE = "params.yaml"


def repo_root(start: Path | None = None) -> Path:
    """Return the nearest folder at or above `start` (default: cwd) that holds dvc.yaml."""
    here = (start or Path.cwd()).resolve()
    for folder in (here, *here.parents):
        if (folder / "dvc.yaml").exists():
            return folder
    return here


def conf_dir() -> Path:
    """Return the Hydra tree of the repository being run (the package's own as a fallback)."""
    local = repo_root() / "conf"
    return local if local.is_dir() else Path(__file__).resolve().parents[2] / "conf"


def compose(overrides: typing.Sequence[str] = ()) -> DictConfig:
    """Return the Hydra composition of conf/config.yaml with `overrides`, without the hydra node."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return hydra_compose(config_name="config", overrides=list(overrides))


def plain(cfg: DictConfig) -> dict:
    """Return the config as plain, resolved Python containers without the hydra node."""
    data = OmegaConf.to_container(cfg, resolve=True)
    data.pop("hydra", None)
    return data


def load_params(path: Path | None = None) -> dict:
    """Return params.yaml as a plain dict (safe loader)."""
    path = path or repo_root() / PARAMS_FILE
    with open(path) as f:
        return yaml.safe_load(f)


def simulated_missions(raw_dir, simulated) -> bool:
    """Return True when data.raw_dir is the simulator's folder (paths.simulated), where GT attitude is exact."""
    return raw_dir is not None and simulated is not None and Path(raw_dir).resolve() == Path(simulated).resolve()


def job_threads(threads: int, parallel_jobs: int | None, cpus: int | None = None) -> int:
    """Return the torch threads of one job when `parallel_jobs` run at once on this machine's cores.

    A Hydra launcher that runs jobs side by side (joblib: n_jobs, -1 for one per core) would otherwise
    give each job train.threads of its own and oversubscribe the cores; a job never gets more than asked.
    """
    cpus = cpus or os.cpu_count() or 1
    if not parallel_jobs:
        return threads
    jobs = cpus if parallel_jobs < 0 else parallel_jobs
    return max(1, min(threads, cpus // jobs))


def _check_type(value, hint, key: str):
    """Return `value` converted to `hint` or raise ConfigError naming `key`."""
    origin = typing.get_origin(hint)
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        (item,) = set(typing.get_args(hint)) - {Ellipsis} or {object}
        return tuple(_check_type(v, item, f"{key}[{i}]") for i, v in enumerate(value))
    if origin is typing.Union or (origin is not None and str(origin) == "<class 'types.UnionType'>"):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        return _check_type(value, next(a for a in args if a is not type(None)), key)
    if hint in (int, float, str, bool):
        if isinstance(value, bool) != (hint is bool) or not isinstance(value, hint):
            raise ConfigError(f"{key}: expected {hint.__name__}, got {value!r}")
    return value


def to_dataclass(cls, node, key: str):
    """Return `cls` built from the mapping `node`; unknown or missing keys and wrong types raise ConfigError.

    Every field must be given: conf/ is the one source of the values, and a key deleted there must
    fail rather than fall back to a dataclass default.
    """
    if isinstance(node, DictConfig):
        node = OmegaConf.to_container(node, resolve=True)
    if not isinstance(node, dict):
        raise ConfigError(f"{key}: expected a mapping, got {node!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(node) - names)
    if unknown:
        raise ConfigError(f"{key}.{unknown[0]}: unknown key (known: {', '.join(sorted(names))})")
    missing = [f.name for f in dataclasses.fields(cls) if f.name not in node]
    if missing:
        raise ConfigError(f"{key}.{missing[0]}: missing; every key of {key} must be set in conf/")
    values = {}
    for name, value in node.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            values[name] = to_dataclass(hint, value, f"{key}.{name}")
        else:
            values[name] = _check_type(value, hint, f"{key}.{name}")
    return cls(**values)


def main(argv: list[str] | None = None) -> int:
    """Write params.yaml from conf/ (or, with --check, exit 1 when they differ)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare instead of writing")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. profile=tiny")
    args = parser.parse_args(argv)
    composed = plain(compose(args.overrides))
    target = repo_root() / PARAMS_FILE
    if args.check:
        if load_params(target) != composed:
            print(f"{target}: differs from the composition of conf/; run python -m stbeamsnet.config", file=sys.stderr)
            return 1
        print(f"{target}: agrees with conf/")
        return 0
    with open(target, "w") as f:
        f.write("# Composed from conf/ by `python -m stbeamsnet.config`; edit conf/, not this file.\n")
        yaml.safe_dump(composed, f, sort_keys=False)
    print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
