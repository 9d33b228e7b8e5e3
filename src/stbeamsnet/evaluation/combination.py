"""ST-BeamsNet and a baseline combined: the forecast w v_ST + (1 - w) v_B, one weight per outage step.

Through a long outage the network's recursion drifts while a baseline's held mean does not, and which of the two
errs less changes with the step. Two partners B, each its own method (names.PARTNERS):
- MA (ST-BeamsNet + MA, `st_beamsnet_ma`);
- MA-turn (ST-BeamsNet + MA-turn, `st_beamsnet_turn`): MA with the sway of the turn since the outage began
  (evaluation/turn.py). On the validation missions it has the lower error of the velocity vector, which the
  navigation integrates, and the higher error of the speed, the paper's metric (docs/verdict.md): each is the
  better combination by one of the two.

Their combination with the weight that minimises the squared error (Bates and Granger's),

    w = (S_bb - S_sb) / (S_ss + S_bb - 2 S_sb),  S_ab = mean(e_a e_b),

clipped to [0, 1], is fitted on the fold's validation missions, never on the test mission: the one-epoch
forecast's on their every epoch, each later step's on their long outages under every noise draw, where the
variance scales are fitted too (coverage.py). A validation mission holds few long outages (about 25 rows per
step on a 320 s mission), too few for a weight per step and axis: the first version's step-1 weights, fitted on
those rows alone, scored worse than the network alone on the same missions' every epoch (0.0594 against 0.0573
m/s, the default run). So the moments S_ab are summed over the axes and over the WINDOW steps around each step.
Even so a later step's weight is mostly one mission's luck: fitted on one validation mission and scored on
another, the fitted weights (0 to 1 from mission to mission at the same step) scored worse than the plain mean of
the two over the steps, on simulated and real missions and with either partner (benchmarks/weight_screen.py). So
a later step keeps the share SHARE of the way from 1/2 to its fitted weight, the share that scored best there on
average; step 1's, from every validation epoch, is kept whole.
Its standard deviation is 1 before calibration, as the network's: the validation missions' RMS error per step
and axis after it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from stbeamsnet.evaluation.coverage import table_steps
from stbeamsnet.names import COMBINED, MODEL, PARTNERS, TURNED, columns, std_columns, true_columns

WEIGHT_KEYS = {COMBINED: "combination_weights", TURNED: "turn_weights"}  # where validation.json keeps each one's
WINDOW = 5  # steps whose moments make one step's weight (2 either side; fewer at the ends)
SHARE = 0.25  # of a later step's fitted weight kept, the rest 1/2 (benchmarks/weight_screen.py)


def weight(e_s: np.ndarray, e_m: np.ndarray) -> float:
    """Return the network's weight of least squared error over errors e_s, e_m (N, 3), the axes pooled."""
    ss, mm, sm = float(np.sum(e_s * e_s)), float(np.sum(e_m * e_m)), float(np.sum(e_s * e_m))
    spread = ss + mm - 2 * sm  # the squared difference of the two forecasts: 0 only where they agree everywhere
    return float(np.clip((mm - sm) / spread, 0.0, 1.0)) if spread > 0 else 0.5


def errors(table: pd.DataFrame, partner: str) -> tuple[np.ndarray, np.ndarray]:
    """Return the network's and the partner's errors (N, 3) in a forecast table."""
    truth = table[true_columns()].to_numpy(np.float64)
    return table[columns(MODEL)].to_numpy(np.float64) - truth, table[columns(partner)].to_numpy(np.float64) - truth


def fitted_weights(long: pd.DataFrame, name: str = COMBINED) -> list[float]:
    """Return the network's weight of least squared error (steps,) in the combination `name` at each step 1..max of a
    long-outage table, from the table's rows of the WINDOW steps around it."""
    e_s, e_m = errors(long, PARTNERS[name])
    step = table_steps(long)
    windows = (np.abs(step - s) <= WINDOW // 2 for s in range(1, step.max() + 1))
    return [weight(e_s[rows], e_m[rows]) for rows in windows]


def combination_weights(
    long: pd.DataFrame, one_epoch: tuple[np.ndarray, np.ndarray], name: str = COMBINED
) -> list[list[float]]:
    """Return the network's weight (steps, 3) in the combination `name` at each step 1..max of a long-outage table,
    the same on each axis: step 1's from the one-epoch errors (network, partner; (N, 3) each), a later step's the
    share SHARE of the way from 1/2 to its `fitted_weights`."""
    later = [0.5 + SHARE * (w - 0.5) for w in fitted_weights(long, name)[1:]]
    return [[w] * 3 for w in [weight(*one_epoch), *later]]


def combine(table: pd.DataFrame, weights: list[list[float]], name: str = COMBINED) -> pd.DataFrame:
    """Return the table with the combination `name`'s columns (and a standard deviation of 1) after the network's
    and any combination before it; a row beyond the weights' steps takes the last step's."""
    w = np.asarray(weights, np.float64)
    w = w[np.minimum(table_steps(table), len(w)) - 1]
    partner = table[columns(PARTNERS[name])].to_numpy(np.float64)
    v = w * table[columns(MODEL)].to_numpy(np.float64) + (1 - w) * partner
    added = pd.DataFrame(np.column_stack([v, np.ones_like(v)]), columns=columns(name) + std_columns(name))
    ends = [c for m in (MODEL, *PARTNERS) for c in (columns(m)[-1], std_columns(m)[-1]) if c in table]
    at = max(list(table.columns).index(c) for c in ends)
    left, right = table.iloc[:, : at + 1], table.iloc[:, at + 1 :]
    return pd.concat([left.reset_index(drop=True), added, right.reset_index(drop=True)], axis=1)
