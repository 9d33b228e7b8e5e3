"""How sure a comparison is: cluster-bootstrap confidence intervals and the Diebold-Mariano test.

A method's speed errors are not independent draws: the epochs of one mission share its motion, and a
network's seeds share everything but their initialisation. The bootstrap therefore resamples whole
clusters (missions, or blocks of consecutive outage epochs within one mission) and, for a method with
several training seeds, the seeds, and recomputes the pooled RMSE from the resampled sums. The
Diebold-Mariano test asks whether the mean squared-error difference against MA is zero, with a
Newey-West (HAC) variance of that mean computed within each mission, whose epochs are a time series.
"""

from __future__ import annotations

import zlib

import numpy as np

CI_LEVEL = 0.95


def cluster_sums(sq_errors: np.ndarray, cluster: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the sums of squared errors (S, C) per seed and cluster, and the rows per cluster (C,).

    `sq_errors` is (S, R): S seeds (1 for a method without seeds) by R rows; `cluster` (R,) labels
    0..C-1 each row's cluster.
    """
    sq_errors = np.atleast_2d(np.asarray(sq_errors, dtype=np.float64))
    n_clusters = int(cluster.max()) + 1
    sums = np.stack([np.bincount(cluster, weights=row, minlength=n_clusters) for row in sq_errors])
    return sums, np.bincount(cluster, minlength=n_clusters).astype(np.float64)


def resample_weights(n: int, reps: int, rng: np.random.Generator) -> np.ndarray:
    """Return (reps, n) counts of how often each of n units is drawn, n draws with replacement per replicate."""
    return rng.multinomial(n, np.full(n, 1.0 / n), size=reps).astype(np.float64)


def bootstrap_rmse(sums: np.ndarray, counts: np.ndarray, clusters: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """Return the pooled RMSE of each replicate: clusters (reps, C) and seeds (reps, S) are draw counts."""
    sse = np.einsum("bs,sc,bc->b", seeds, sums, clusters)
    rows = (clusters @ counts) * seeds.sum(axis=1)
    return np.sqrt(sse / rows)


def interval(replicates: np.ndarray, level: float = CI_LEVEL) -> list[float]:
    """Return the percentile interval [low, high] of bootstrap replicates."""
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(replicates, [tail, 100 - tail])
    return [float(low), float(high)]


def compare(
    sq_errors: dict[str, np.ndarray], cluster: np.ndarray, reference: str, reps: int, rng: np.random.Generator
) -> dict[str, dict]:
    """Return per method its pooled RMSE, its CI, its improvement over `reference` [%] and that CI.

    `sq_errors[m]` is (S_m, R) over the same R rows for every method. Every method sees the same
    resampled clusters in a replicate, so the improvement's CI carries their shared difficulty; a method's
    seeds are resampled on top, by a generator of its own name, so that a method added or removed changes no
    other method's interval.
    """
    clusters = resample_weights(int(cluster.max()) + 1, reps, rng)
    key = int(rng.integers(2**32))
    replicates, out = {}, {}
    for m, e in sq_errors.items():
        sums, counts = cluster_sums(e, cluster)
        n_seeds = len(sums)
        own = np.random.default_rng([key, zlib.crc32(m.encode())])
        seeds = resample_weights(n_seeds, reps, own) if n_seeds > 1 else np.ones((reps, 1))
        replicates[m] = bootstrap_rmse(sums, counts, clusters, seeds)
        out[m] = {"rmse": float(np.sqrt(sums.sum() / (counts.sum() * n_seeds))), "rmse_ci": interval(replicates[m])}
    ref = replicates[reference]
    for m in out:
        out[m]["vs_ma_pct"] = 100 * (1 - out[m]["rmse"] / out[reference]["rmse"])
        out[m]["vs_ma_ci"] = interval(100 * (1 - replicates[m] / ref))
    return out


def newey_west_variance(d: np.ndarray, group: np.ndarray, lags: int) -> float:
    """Return the HAC (Bartlett-kernel) variance of the mean of d, autocovariances taken within each group."""
    d = np.asarray(d, dtype=np.float64)
    centred = d - d.mean()
    total = float(centred @ centred)
    for k in range(1, lags + 1):
        same = group[k:] == group[:-k]
        total += 2 * (1 - k / (lags + 1)) * float(np.sum(centred[k:][same] * centred[:-k][same]))
    return total / len(d) ** 2


def diebold_mariano(
    loss: np.ndarray, loss_reference: np.ndarray, group: np.ndarray, lags: int | None = None
) -> dict[str, float]:
    """Return the Diebold-Mariano statistic and two-sided p-value of mean(loss - loss_reference) = 0.

    Rows are epochs in time order within each `group` (mission). Negative statistics favour `loss`.
    The lag defaults to the cube root of the longest group's length.
    """
    d = np.asarray(loss, dtype=np.float64) - np.asarray(loss_reference, dtype=np.float64)
    if lags is None:
        lags = int(np.bincount(np.unique(group, return_inverse=True)[1]).max() ** (1 / 3))
    variance = newey_west_variance(d, group, lags)
    if variance <= 0:
        return {"dm_stat": float("nan"), "dm_p": float("nan")}
    from scipy import stats  # here, not at the top: every train entry imports this module, and scipy.stats costs ~1 s

    statistic = float(d.mean() / np.sqrt(variance))
    return {"dm_stat": statistic, "dm_p": float(2 * stats.norm.sf(abs(statistic)))}


def blocks(n: int, size: int) -> np.ndarray:
    """Return cluster labels 0, 0, .., 1, 1, .. for n consecutive rows in blocks of `size`."""
    return np.arange(n) // size
