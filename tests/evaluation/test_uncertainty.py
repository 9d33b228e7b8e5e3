import numpy as np
import pytest

from stbeamsnet.evaluation.uncertainty import (
    blocks,
    bootstrap_rmse,
    cluster_sums,
    compare,
    diebold_mariano,
    interval,
    resample_weights,
)


def heterogeneous_errors(rng, n_clusters=30, rows=40):
    """Return errors whose clusters differ in spread: sigma ~ U(0.5, 1.5), so the pooled RMSE of the
    population of clusters is sqrt(E[sigma^2]) = sqrt(1 + 1/12)."""
    sigma = rng.uniform(0.5, 1.5, n_clusters)
    cluster = np.repeat(np.arange(n_clusters), rows)
    return rng.normal(0.0, sigma[cluster]), cluster


def test_the_cluster_bootstrap_ci_covers_the_population_rmse_about_95_percent_of_the_time():
    rng = np.random.default_rng(0)
    truth = np.sqrt(1 + 1 / 12)
    hits = 0
    for _ in range(300):
        e, cluster = heterogeneous_errors(rng)
        sums, counts = cluster_sums(e**2, cluster)
        replicates = bootstrap_rmse(sums, counts, resample_weights(len(counts), 500, rng), np.ones((500, 1)))
        low, high = interval(replicates)
        hits += low <= truth <= high
    assert 0.90 <= hits / 300 <= 0.985


def test_resampling_rows_instead_of_clusters_would_be_overconfident():
    # The same errors, each row its own cluster: the interval is much narrower than the cluster one.
    rng = np.random.default_rng(1)
    e, cluster = heterogeneous_errors(rng)
    by_cluster = compare({"a": e[None] ** 2, "ma": e[None] ** 2}, cluster, "ma", 500, rng)["a"]["rmse_ci"]
    by_row = compare({"a": e[None] ** 2, "ma": e[None] ** 2}, np.arange(len(e)), "ma", 500, rng)["a"]["rmse_ci"]
    assert (by_row[1] - by_row[0]) < 0.8 * (by_cluster[1] - by_cluster[0])


def test_compare_gives_each_method_its_rmse_and_its_improvement_over_the_reference_with_cis():
    rng = np.random.default_rng(2)
    cluster = np.repeat(np.arange(12), 50)
    truth = rng.normal(size=len(cluster))
    ma = truth + rng.normal(0, 0.10, len(cluster))
    seeds = np.stack([truth + rng.normal(0, 0.07, len(cluster)) for _ in range(3)])
    out = compare({"net": (seeds - truth) ** 2, "ma": (ma - truth)[None] ** 2}, cluster, "ma", 1000, rng)
    assert out["net"]["rmse"] == pytest.approx(np.sqrt(np.mean((seeds - truth) ** 2)))
    assert out["ma"]["vs_ma_pct"] == 0 and out["ma"]["vs_ma_ci"] == [0.0, 0.0]
    low, high = out["net"]["vs_ma_ci"]
    assert low < out["net"]["vs_ma_pct"] < high and 20 < low and high < 40  # 30 % better by construction
    assert out["net"]["rmse_ci"][0] < 0.07 < out["net"]["rmse_ci"][1]


def test_a_method_added_leaves_every_other_methods_intervals_as_they_were():
    rng = np.random.default_rng(4)
    cluster = np.repeat(np.arange(9), 40)
    truth = rng.normal(size=len(cluster))
    net = np.stack([truth + rng.normal(0, 0.07, len(cluster)) for _ in range(3)])
    other = np.stack([truth + rng.normal(0, 0.08, len(cluster)) for _ in range(3)])
    ma = truth + rng.normal(0, 0.10, len(cluster))
    before = {"net": (net - truth) ** 2, "ma": (ma - truth)[None] ** 2}
    after = {"other": (other - truth) ** 2, "net": before["net"], "ma": before["ma"]}  # drawn before "net"
    alone = compare(before, cluster, "ma", 300, np.random.default_rng(5))
    beside = compare(after, cluster, "ma", 300, np.random.default_rng(5))
    assert beside["net"] == alone["net"] and beside["ma"] == alone["ma"]
    assert beside["other"]["rmse_ci"] != alone["net"]["rmse_ci"]


def ar1(rng, n, phi=0.5):
    e = np.zeros(n)
    shocks = rng.normal(size=n)
    for t in range(1, n):
        e[t] = phi * e[t - 1] + shocks[t]
    return e


def test_diebold_mariano_rejects_a_forecaster_worse_by_construction():
    rng = np.random.default_rng(3)
    group = np.repeat(np.arange(9), 99)
    good, bad = ar1(rng, len(group)), 1.3 * ar1(rng, len(group))
    out = diebold_mariano(good**2, bad**2, group)
    assert out["dm_stat"] < 0 and out["dm_p"] < 0.01
    assert diebold_mariano(bad**2, good**2, group)["dm_stat"] > 0


def test_diebold_mariano_rejects_equal_forecasters_at_about_its_level():
    rng = np.random.default_rng(4)
    group = np.repeat(np.arange(9), 99)
    rejected = [
        diebold_mariano(ar1(rng, len(group)) ** 2, ar1(rng, len(group)) ** 2, group)["dm_p"] < 0.05 for _ in range(300)
    ]
    assert np.mean(rejected) < 0.10


def test_hac_variance_sees_autocorrelation_that_the_plain_variance_misses():
    rng = np.random.default_rng(5)
    group = np.repeat(np.arange(9), 99)
    d = ar1(rng, len(group), phi=0.8)
    plain = diebold_mariano(d, np.zeros_like(d), group, lags=0)
    hac = diebold_mariano(d, np.zeros_like(d), group, lags=10)
    assert abs(hac["dm_stat"]) < abs(plain["dm_stat"])


def test_blocks_label_consecutive_rows():
    assert blocks(7, 3).tolist() == [0, 0, 0, 1, 1, 1, 2]
