"""Long outages of the horizon evaluation never span the windows dropped for invalid DVL epochs."""

import numpy as np

from stbeamsnet.data.dataset import DatasetConfig, OutageConfig, build_windows, mission_seed
from stbeamsnet.evaluation.horizon import long_outages
from tables import mission_table


def windows(valid=None):
    table = mission_table(60, window=10)
    return build_windows(table, "M", DatasetConfig(), OutageConfig(), mission_seed(1, "M"), window=10, valid=valid)


def test_clean_missions_cut_outages_as_before():
    s = windows()
    long = long_outages(s, 10)
    starts = long["epoch"][long["step"] == 0]
    assert starts.tolist() == [4, 17, 30, 43]  # every max_s + n samples from the first, whole outages only


def test_outages_restart_after_a_gap_and_stay_consecutive():
    valid = np.ones(60, dtype=bool)
    valid[21] = False  # epoch 22: windows with targets 22 .. 25 are dropped
    s = windows(valid)
    assert not set(range(22, 26)) & set(s["epoch"].tolist())
    long = long_outages(s, 10)
    for k in np.unique(long["outage"]):
        epochs = long["epoch"][long["outage"] == k]
        assert np.array_equal(np.diff(epochs), np.ones(len(epochs) - 1))  # no outage spans the gap
    assert long["epoch"][long["step"] == 0].tolist() == [4, 26, 39]
