"""The methods' names, labels and columns: the one registry every table, metric and figure reads.

A predictions table has `mission, t_s, vx_true, vy_true, vz_true`, then `<method>_vx, _vy, _vz` for
every method, and `<method>_sx, _sy, _sz` (its standard deviation) for a method that gives one; the methods
of a table are found from its columns, so a forecaster added to `evaluation.baselines` appears in the predictions,
the metrics and the report without more code.
"""

from __future__ import annotations

import pandas as pd

MODEL = "st_beamsnet"  # the network as configured (model.*, train.*), one forecast per training seed
ENSEMBLE = "st_beamsnet_ens"  # the mean of the seeds' forecasts
PAPER = "st_beamsnet_paper"  # the network in the paper's setup (paper_setup.*)
COMBINED = "st_beamsnet_ma"  # the network and MA combined per outage step (evaluation/combination.py), per seed
TURNED = "st_beamsnet_turn"  # the network and MA-turn combined the same way: the velocity vector's combination
MA = "ma"  # the paper's reference: the moving average of the n past vectors
MA_TURN = "ma_turn"  # MA with the sway and heave of the turn rates' change (evaluation/turn.py), fitted per fold
KF = "kf"  # the INS/DVL Kalman filter (evaluation/kalman.py), fitted on each fold's fit missions
ORACLE = "oracle"  # the noise floor, not a competitor
INS = "ins"  # navigation: the INS alone through an outage (the navigate stage's unaided track)
DVL = "dvl"  # navigation: aided by the true DVL vector, the floor the attitude and the frames leave
NETWORKS = (MODEL, ENSEMBLE, COMBINED, TURNED, PAPER)
SEEDED = {MODEL: (MODEL, COMBINED, TURNED), PAPER: (PAPER,)}  # the methods of each setup's runs, one per seed
PARTNERS = {COMBINED: MA, TURNED: MA_TURN}  # each combination's partner of the network
AXES = ("vx", "vy", "vz")
LABELS = {
    MODEL: "ST-BeamsNet",
    ENSEMBLE: "ST-BeamsNet (ensemble)",
    PAPER: "ST-BeamsNet (paper setup)",
    COMBINED: "ST-BeamsNet + MA",
    TURNED: "ST-BeamsNet + MA-turn",
    MA: "MA",
    MA_TURN: "MA-turn",
    KF: "INS/DVL KF",
    ORACLE: "oracle",
    INS: "INS only",
    DVL: "true DVL (floor)",
}


def label(method: str) -> str:
    """Return a method's display name."""
    return LABELS.get(method, method)


def track_label(track: str) -> str:
    """Return a navigation track's display name: INS only, the true DVL's floor, or '<method>-aided'."""
    return label(track) if track in (INS, DVL) else f"{label(track)}-aided"


def true_columns() -> list[str]:
    """Return the columns of the true velocity: vx_true, vy_true, vz_true."""
    return [f"{a}_true" for a in AXES]


def columns(method: str) -> list[str]:
    """Return the columns of a method's forecast: <method>_vx, _vy, _vz."""
    return [f"{method}_{a}" for a in AXES]


def std_columns(method: str) -> list[str]:
    """Return the columns of a method's forecast standard deviation per axis: <method>_sx, _sy, _sz."""
    return [f"{method}_s{a[1]}" for a in AXES]


def dof_columns(method: str) -> list[str]:
    """Return the columns of a method's forecast degrees of freedom per axis (evaluation/coverage.py): <method>_nx,
    _ny, _nz."""
    return [f"{method}_n{a[1]}" for a in AXES]


def forecast_columns(method: str) -> list[str]:
    """Return every column of a method's forecast: its velocity, standard deviation and degrees of freedom."""
    return columns(method) + std_columns(method) + dof_columns(method)


def methods_of(table: pd.DataFrame) -> list[str]:
    """Return the method names of a forecast table, in column order."""
    return [c[:-3] for c in table.columns if c.endswith("_vx") and c != "vx_true"]


def run_name(seed: int, setup: str = "configured") -> str:
    """Return the name a fold's run of one setup and seed gives its model folder and files: seed42, paper_seed42."""
    return f"seed{seed}" if setup == "configured" else f"{setup}_seed{seed}"
