"""How sure a new mission can be: statistics whose units are the test missions, one improvement over MA each.

The Diebold-Mariano test (evaluation.uncertainty) counts outage epochs, hundreds per mission, so its p says
how sure the missions seen are, not how a new one will go. With 4..9 missions only the missions themselves
can say that: a Student-t interval of their mean improvement, an exact sign-flip permutation test of mean 0
(which needs no normality) and the binomial sign test on how many beat MA.
"""

from __future__ import annotations

import numpy as np

from stbeamsnet.evaluation.uncertainty import CI_LEVEL

EXACT_MISSIONS = 12  # up to this many, the sign-flip test enumerates all 2^n sign patterns (4096)


def across_missions(
    gains_pct: np.ndarray, resamples: int, rng: np.random.Generator, level: float = CI_LEVEL
) -> dict[str, object]:
    """Return the missions' count, mean improvement over MA [%], its Student-t interval, the two-sided
    sign-flip and sign-test p-values of no improvement, and how many missions are better than MA.

    `gains_pct` holds one improvement over MA [%] per test mission; `rng` draws `resamples` sign patterns
    only when there are more than EXACT_MISSIONS missions.
    """
    from scipy import stats  # here, not at the top: every train entry imports evaluate, and scipy.stats costs ~1 s

    gains = np.asarray(gains_pct, dtype=np.float64)
    n, better = len(gains), int(np.sum(gains > 0))
    mean = float(gains.mean()) if n else float("nan")
    t_ci = [float("nan"), float("nan")]
    if n >= 2:
        t_ci = [float(x) for x in stats.t.interval(level, n - 1, loc=mean, scale=stats.sem(gains))]
    # scipy refuses a single observation; its two sign patterns give p = 1 exactly.
    sign_flip_p = float("nan") if n == 0 else 1.0
    if n >= 2:
        flips = stats.permutation_test(
            (gains,),
            np.mean,
            permutation_type="samples",  # one sample: the permutations are sign flips
            n_resamples=np.inf if n <= EXACT_MISSIONS else resamples,  # inf: every pattern, an exact p
            rng=rng,
        )
        sign_flip_p = float(flips.pvalue)
    # A mission exactly level with MA carries no sign: the sign test leaves it out, as is usual.
    signed = int(np.count_nonzero(gains))
    sign_test_p = float(stats.binomtest(better, signed).pvalue) if signed else float("nan")
    return {
        "missions": n,
        "mean_pct": mean,
        "t_ci": t_ci,
        "sign_flip_p": sign_flip_p,
        "sign_test_p": sign_test_p,
        "better": better,
    }
