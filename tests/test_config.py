from dataclasses import dataclass

import pytest

from stbeamsnet.config import ConfigError, compose, load_params, plain, to_dataclass
from stbeamsnet.data.dataset import DatasetConfig


def test_params_yaml_is_the_composition_of_conf():
    assert load_params() == plain(compose()), "params.yaml is stale: run python -m stbeamsnet.config"


def test_profiles_change_what_they_claim():
    tiny = plain(compose(["profile=tiny"]))
    paper = plain(compose(["profile=paper"]))
    default, full = plain(compose()), plain(compose(["profile=full"]))
    assert tiny["profile_name"] == "tiny" and tiny["simulate"]["n_missions"] == 3
    assert tiny["split"]["test_missions"] == ["Trajectory1", "Trajectory2"]  # the third only fits and validates
    # full is the default run trained longer on missions as long as the real logs and a longer study, nothing else;
    # both score every mission as a test fold.
    assert (default["simulate"]["duration_s"], full["simulate"]["duration_s"]) == (320, 400)
    assert len(default["split"]["test_missions"]) == len(full["split"]["test_missions"]) == 9
    assert default["tune"]["fold"] in default["split"]["test_missions"]
    assert (default["tune"]["n_trials"], full["tune"]["n_trials"]) == (3, 6)
    assert (default["train"]["max_epochs"], full["train"]["max_epochs"]) == (5, 16)
    # The paper setup's row trains with the configured model's budget in every profile: like compared with like.
    for cfg in (tiny, default, full, paper):
        budget = {k: cfg["train"][k] for k in ("max_epochs", "patience")}
        assert {k: cfg["paper_setup"]["train"][k] for k in budget} == budget, cfg["profile_name"]
    epochs = {"max_epochs", "patience"}
    for cfg in (default, full):
        cfg.pop("profile_name")
        cfg["simulate"].pop("duration_s")
        cfg["tune"].pop("n_trials")
        for part in (cfg["train"], cfg["paper_setup"]["train"], cfg["tune"]):
            for key in epochs & part.keys():
                part.pop(key)
    assert full == default
    assert paper["simulate"]["duration_s"] * paper["simulate"]["n_missions"] == pytest.approx(13887, abs=10)
    table1 = {"alpha": 2, "beta": 1, "gamma": 1, "D": 128, "h": 8, "ffe": 256, "b": 2, "k": 3}
    assert paper["paper_setup"]["model"] == {
        **table1,
        "dvl_gamma": 1,
        "integrals": False,
        "rotation": False,
        "levelled": False,
    }


def test_override_reaches_the_composition():
    assert plain(compose(["model.D=64"]))["model"]["D"] == 64


@dataclass(frozen=True)
class Inner:
    std_mps: float = 1.0


@dataclass(frozen=True)
class Outer:
    n: int = 3
    inner: Inner = Inner()


def test_to_dataclass_converts_and_rejects():
    assert to_dataclass(Outer, {"n": 4, "inner": {"std_mps": 2}}, "x") == Outer(4, Inner(2.0))
    with pytest.raises(ConfigError, match=r"x\.nn: unknown key"):
        to_dataclass(Outer, {"nn": 4}, "x")
    with pytest.raises(ConfigError, match=r"x\.n: expected int, got 'three'"):
        to_dataclass(Outer, {"n": "three", "inner": {"std_mps": 1.0}}, "x")
    with pytest.raises(ConfigError, match=r"x\.inner\.std_mps: expected float"):
        to_dataclass(Outer, {"n": 3, "inner": {"std_mps": "big"}}, "x")
    with pytest.raises(ConfigError, match=r"x\.inner: missing"):
        to_dataclass(Outer, {"n": 3}, "x")


def test_dataset_section_of_conf_is_a_valid_dataclass():
    cfg = compose()
    assert to_dataclass(DatasetConfig, cfg.dataset, "dataset").noise.std_mps == 0.042


def test_mlflow_ui_binds_to_the_loopback_unless_told_otherwise():
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]

    def ui_line(*args):
        out = subprocess.run(["make", "-n", "ui", *args], cwd=root, capture_output=True, text=True, check=True).stdout
        return next(line for line in out.replace("\\\n", " ").splitlines() if "mlflow ui" in line)

    assert "--host 127.0.0.1 --port 5000" in ui_line()
    assert "--host 0.0.0.0 --port 8080" in ui_line("HOST=0.0.0.0", "PORT=8080")
    assert "sqlite:///" in ui_line()


def test_simulated_missions_compares_folders_not_spellings(tmp_path, monkeypatch):
    from stbeamsnet.config import simulated_missions

    monkeypatch.chdir(tmp_path)
    assert simulated_missions("./data/raw", "data/raw") and simulated_missions(tmp_path / "data/raw", "data/raw/")
    assert not simulated_missions("../shared/data/snapir-akit", "data/raw")
    assert not simulated_missions(None, "data/raw") and not simulated_missions("data/raw", None)


def test_every_dataclass_default_is_the_value_of_conf():
    from stbeamsnet.data.calibrate import CalibrateConfig
    from stbeamsnet.data.dataset import OutageConfig
    from stbeamsnet.data.ingest import IngestConfig
    from stbeamsnet.data.layout import Layout
    from stbeamsnet.data.simulate import SimConfig
    from stbeamsnet.evaluation.horizon import HorizonConfig
    from stbeamsnet.model.network import ModelConfig
    from stbeamsnet.model.settings import TrainConfig
    from stbeamsnet.tuning.settings import TuneConfig

    cfg = compose(["~profile"])  # conf/config.yaml itself; a profile overrides some of it
    sections = {
        "simulate": SimConfig,
        "ingest": IngestConfig,
        "layout": Layout,
        "dataset": DatasetConfig,
        "outage": OutageConfig,
        "horizon": HorizonConfig,
        "model": ModelConfig,
        "train": TrainConfig,
        "tune": TuneConfig,
        "calibrate": CalibrateConfig,
    }
    for key, cls in sections.items():
        assert to_dataclass(cls, cfg[key], key) == cls(), f"{cls.__name__}'s defaults differ from conf/ {key}"


def test_a_key_deleted_from_conf_is_refused_not_defaulted():
    from stbeamsnet.model.settings import TrainConfig

    train = plain(compose())["train"]
    del train["patience"]
    with pytest.raises(ConfigError, match=r"train\.patience: missing"):
        to_dataclass(TrainConfig, train, "train")
