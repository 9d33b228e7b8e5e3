"""ST-BeamsNet and MA combined: the forecast w v_ST + (1 - w) v_MA, one weight per outage step and axis.

Through a long outage the network's recursion drifts while MA's held mean does not, and which of the two errs
less changes with the step. Their combination with the weight that minimises the squared error (Bates and
Granger's),

    w = (S_mm - S_sm) / (S_ss + S_mm - 2 S_sm),  S_ab = mean(e_a e_b),

clipped to [0, 1], is fitted on the fold's validation missions' long outages under every noise draw, where the
variance scales are too (coverage.py), never on the test mission. The one-epoch forecast takes step 1's weight.
Its standard deviation is 1 before calibration, as the network's: the validation missions' RMS error per step
and axis after it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from stbeamsnet.evaluation.coverage import table_steps
from stbeamsnet.names import COMBINED, MA, MODEL, columns, std_columns, true_columns


def combination_weights(table: pd.DataFrame) -> list[list[float]]:
    """Return the weight of the network (steps, 3) at each step 1..max and axis of a long-outage table."""
    truth = table[true_columns()].to_numpy(np.float64)
    e_s = table[columns(MODEL)].to_numpy(np.float64) - truth
    e_m = table[columns(MA)].to_numpy(np.float64) - truth
    step = table_steps(table)
    out = []
    for s in range(1, int(step.max()) + 1):
        rows = step == s
        ss, mm, sm = (np.mean(a[rows] * b[rows], axis=0) for a, b in ((e_s, e_s), (e_m, e_m), (e_s, e_m)))
        spread = ss + mm - 2 * sm  # the variance of e_s - e_m: 0 only when the two forecasts agree everywhere
        w = np.where(spread > 0, (mm - sm) / np.where(spread > 0, spread, 1.0), 0.5)
        out.append(np.clip(w, 0.0, 1.0).tolist())
    return out


def combine(table: pd.DataFrame, weights: list[list[float]]) -> pd.DataFrame:
    """Return the table with the combined forecast's columns (and a standard deviation of 1) after the network's;
    a row beyond the weights' steps takes the last step's."""
    w = np.asarray(weights, np.float64)
    w = w[np.minimum(table_steps(table), len(w)) - 1]
    v = w * table[columns(MODEL)].to_numpy(np.float64) + (1 - w) * table[columns(MA)].to_numpy(np.float64)
    added = pd.DataFrame(np.column_stack([v, np.ones_like(v)]), columns=columns(COMBINED) + std_columns(COMBINED))
    at = list(table.columns).index(std_columns(MODEL)[-1] if std_columns(MODEL)[-1] in table else columns(MODEL)[-1])
    left, right = table.iloc[:, : at + 1], table.iloc[:, at + 1 :]
    return pd.concat([left.reset_index(drop=True), added, right.reset_index(drop=True)], axis=1)
