import json

import numpy as np
import pytest

from stbeamsnet.data.samples import save
from stbeamsnet.data.split import fit_stats, make_folds, make_split, read_folds
from stbeamsnet.errors import ConfigError
from tables import mission_samples

MISSIONS = [f"Trajectory{i}" for i in range(1, 6)]


def test_folds_keep_test_out_of_validation_and_fit():
    folds = make_folds(MISSIONS, MISSIONS, n_val=2)
    assert [f.test for f in folds] == MISSIONS
    for f in folds:
        assert f.test not in f.val and f.test not in f.fit
        assert not set(f.val) & set(f.fit)
        assert sorted([f.test, *f.val, *f.fit]) == sorted(MISSIONS)
    assert folds[4].val == ("Trajectory1", "Trajectory2")


def test_folds_refuse_unknown_missions_and_impossible_validation():
    with pytest.raises(ConfigError, match="split.test_missions: Trajectory9 is not an ingested mission"):
        make_folds(MISSIONS, ["Trajectory9"], 1)
    with pytest.raises(ConfigError, match="split.n_val"):
        make_folds(MISSIONS, MISSIONS, 4)
    # Three missions leave one to validate, and the error says how to ask for it.
    with pytest.raises(ConfigError, match=r"between 1 and 1 for 3 missions, got 2 \(-S split.n_val=1"):
        make_folds(MISSIONS[:3], MISSIONS[:2], 2)
    with pytest.raises(ConfigError, match=r"got 0$"):  # too few validation missions: no hint to lower it
        make_folds(MISSIONS, MISSIONS, 0)


def test_no_test_sample_reaches_training_validation_or_statistics(tmp_path):
    # Each mission's velocities sit at their own offset, so any leak shows in the statistics.
    samples = mission_samples(MISSIONS, 24, offset_step=10.0)
    (tmp_path / "dataset").mkdir()
    save(samples, tmp_path / "dataset" / "samples.npz")
    make_split(tmp_path / "dataset", tmp_path / "split", MISSIONS, 1, train_on="all")
    folds = read_folds(tmp_path / "split")
    for name, fold in folds.items():
        stats = json.loads((tmp_path / "split" / "stats" / f"{name}.json").read_text())
        fit = np.isin(samples["mission"], fold.fit)
        expected = fit_stats(samples["imu"][fit], samples["target"][fit])
        assert all(stats[k] == pytest.approx(expected[k]) for k in expected)
        with_test = fit_stats(
            samples["imu"][fit | (samples["mission"] == fold.test)],
            samples["target"][fit | (samples["mission"] == fold.test)],
        )
        assert stats["v_mean"][0] != pytest.approx(with_test["v_mean"][0])
    from stbeamsnet.data.split import fold_samples

    train, val, test = fold_samples(samples, folds["Trajectory3"], "all")
    assert "Trajectory3" not in set(train["mission"]) | set(val["mission"])
    assert set(test["mission"]) == {"Trajectory3"} and test["is_outage"].all()
    assert set(val["mission"]) == {"Trajectory4"}


def test_every_folds_stats_carry_the_dataset_stages_imu_axes(tmp_path):
    samples = mission_samples(MISSIONS, 24)
    (tmp_path / "dataset").mkdir()
    save(samples, tmp_path / "dataset" / "samples.npz")
    make_split(tmp_path / "dataset", tmp_path / "bare", MISSIONS, 1, train_on="all")
    assert "axes" not in json.loads((tmp_path / "bare" / "stats" / "Trajectory1.json").read_text())
    (tmp_path / "dataset" / "summary.json").write_text(json.dumps({"levelling_axes": [1.0, -1.0, 1.0]}))
    make_split(tmp_path / "dataset", tmp_path / "split", MISSIONS, 1, train_on="all")
    for name in MISSIONS:
        assert json.loads((tmp_path / "split" / "stats" / f"{name}.json").read_text())["axes"] == [1.0, -1.0, 1.0]
