"""Navigating each test mission's long outages: every method's EKF track against the GT position.

The train stage's long-outage tables (reports/horizon) give each method's velocity and standard deviation at
every step of every outage and noise draw; the dataset gives the IMU of each step; the ingested missions the GT
position, converted to a local NED frame at the last DVL epoch before each outage (pymap3d). Tracks:
- INS only: the EKF unaided (the Kalman filter's own propagation, integrated);
- <method>-aided: the EKF updated by that method's velocity with its variance, for every method that gives one
  (the Kalman filter aside: it is the INS itself);
- true DVL: updated by the clean DVL vector with the unit under test's variance, the floor left by the attitude
  and the frames (near zero on simulated missions, where the GT attitude is exact).

Scored for each outage length of navigate.outage_s, as the first that many seconds of every long outage: the
final and RMS horizontal position error [m], the final one in % of the distance travelled, the velocity RMSE and
the NEES of the horizontal position against its chi-square 95 % bounds. Those bounds count the outages, not the
rows: an outage's noise draws and seeds repeat its dynamics, so the rows are Kish's effective number of
independent outages (`track_scores`), as a variance scale's degrees of freedom are.

The NEES is of the position covariance calibrated on the fold's validation missions, as a forecast's variance
is: each track's EKF runs through the validation missions' long outages too (the train stage's
<run>.validation.csv), and its position covariance at step l is scaled by their mean NEES at l over 2, the mean
of a consistent filter's, times the predictive factor of that mean (`nees_scales`; consistency.py). The
EKF's estimate is left as it was: the scale is of what it claims to know, since its model of the INS and of a
forecast's error, each fitted on its own, misses how the two are correlated through an outage. The NEES before
that calibration is kept beside (`nees_raw`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.data.samples import select
from stbeamsnet.data.split import newest_imu
from stbeamsnet.errors import ConfigError, InputError
from stbeamsnet.evaluation.coverage import effective_count
from stbeamsnet.evaluation.horizon import long_outages
from stbeamsnet.evaluation.kalman import KalmanFilter
from stbeamsnet.frames import rotation_nb
from stbeamsnet.io import read_json
from stbeamsnet.names import (
    COMBINED,
    DVL,
    INS,
    KF,
    MA,
    MA_TURN,
    MODEL,
    PAPER,
    SEEDED,
    TURNED,
    columns,
    run_name,
    std_columns,
    true_columns,
)
from stbeamsnet.navigation.clocks import (
    STEP_S,
    ClockOffsets,
    clock_offsets,
    gt_attitude,
    interpolated,
    misfit_surface,
    rms_misfit,
)
from stbeamsnet.navigation.consistency import calibrated, horizontal_nees, mean_scale, nees_bounds
from stbeamsnet.navigation.ekf import navigate

GT_POSITION = ("gt_lat", "gt_lon", "gt_alt")  # [rad, rad, m], as ingested
GT_VELOCITY = ("gt_vn", "gt_ve")  # [m/s]: what the position's own steps must agree with
PLAN = (INS, MA, MODEL)  # the tracks of the plan view
AS_STAMPED = ClockOffsets()  # the GT read at the DVL epochs' own times


@dataclass(frozen=True)
class NavigateConfig:
    outage_s: tuple[int, ...] = (10, 30, 60)  # outage lengths scored [s at 1 Hz], each <= horizon.max_s
    max_clock_offset_s: float = 3.0  # the GT clock offsets searched, +- this (navigation/clocks.py) [s]
    adaptive: bool = True  # an aided filter's covariance times its innovations' mean NIS over 3, at least 1 (ekf.py)


def check_navigate(cfg: NavigateConfig, max_s: int) -> None:
    """Raise ConfigError when an outage length is not inside the horizon's outages."""
    bad = [s for s in cfg.outage_s if not 1 <= s <= max_s]
    if not cfg.outage_s or bad:
        raise ConfigError(
            f"navigate.outage_s must be lengths between 1 and horizon.max_s={max_s} [s], got {list(cfg.outage_s)}"
        )
    if not cfg.max_clock_offset_s >= 2 * STEP_S:
        raise ConfigError(f"navigate.max_clock_offset_s must be at least {2 * STEP_S} s, got {cfg.max_clock_offset_s}")


def gt_track(path: Path) -> tuple[np.ndarray, np.ndarray, bool]:
    """Return an ingested mission's DVL epochs' times (T,), GT latitude, longitude, altitude (T, 3), the two
    angles in the order that the GT velocity agrees with (`position_order`), and whether that swapped them."""
    table = pd.read_parquet(path)
    missing = [c for c in GT_POSITION if c not in table]
    if missing:
        raise InputError(f"{path}: no GT position ({', '.join(missing)}): navigate needs it; rerun the ingest stage")
    lla = table[list(GT_POSITION)].to_numpy(np.float64)
    bad = np.flatnonzero(~np.isfinite(lla).all(axis=1))
    if len(bad):
        raise InputError(f"{path}: row {int(bad[0])}: GT position {lla[bad[0]].tolist()} is not finite")
    t_s = table["t_s"].to_numpy(np.float64)
    if not set(GT_VELOCITY) <= set(table.columns):
        return t_s, lla, False
    ordered = position_order(path, t_s, lla, table[list(GT_VELOCITY)].to_numpy(np.float64))
    return t_s, ordered, bool(ordered[0, 0] != lla[0, 0])


def position_order(path: Path, t_s: np.ndarray, lla: np.ndarray, v_ne: np.ndarray) -> np.ndarray:
    """Return the GT position (T, 3) with latitude and longitude in the order whose steps agree with the GT
    north and east velocity, or raise InputError when neither does.

    The real Snapir logs label their latitude (0.573 rad, 32.85 deg N, Haifa) 'Longitude' and their longitude
    'Latitude': read as labelled, the position moves 17.9 m east in 10 s where the GT velocity says 19 m south.
    """
    import pymap3d

    def misfit(order: np.ndarray) -> float:  # RMS of (position step - mean velocity x dt), horizontal [m]
        n, e, _ = pymap3d.geodetic2ned(*order[1:].T, *order[:-1].T, deg=False)
        moved = (v_ne[1:] + v_ne[:-1]) / 2 * np.diff(t_s)[:, None]
        return float(np.sqrt(np.mean((n - moved[:, 0]) ** 2 + (e - moved[:, 1]) ** 2)))

    swapped = lla[:, [1, 0, 2]]
    as_given, other = misfit(lla), misfit(swapped)
    travelled = float(np.mean(np.linalg.norm(v_ne[1:], axis=1) * np.diff(t_s)))
    best, error = (lla, as_given) if as_given <= other else (swapped, other)
    if error > 0.5 * max(travelled, 1e-9):
        raise InputError(
            f"{path}: the GT position's steps disagree with the GT velocity either way round (RMS {as_given:.3g} m as "
            f"labelled, {other:.3g} m with latitude and longitude swapped, {travelled:.3g} m travelled per epoch)"
        )
    return best


def local_ned(t_s: np.ndarray, lla: np.ndarray, t: np.ndarray, t0: np.ndarray) -> np.ndarray:
    """Return the GT position (N, 3) at times t in the local NED frame at the GT position of times t0 [m]."""
    import pymap3d

    at = [np.column_stack([np.interp(x, t_s, lla[:, c]) for c in range(3)]) for x in (t, t0)]
    return np.column_stack(pymap3d.geodetic2ned(*at[0].T, *at[1].T, deg=False))


def by_outage(table: pd.DataFrame, names: list[str]) -> np.ndarray:
    """Return the columns `names` of a long-outage table as (K, L, len(names)): K outage x draw, L steps."""
    L = int(table["step"].max())
    return table[names].to_numpy(np.float64).reshape(-1, L, len(names))


def outage_imu(samples: dict, mission: str, max_s: int, per: int, table: pd.DataFrame) -> np.ndarray:
    """Return the IMU interval (K, L, per, C) of every row of a mission's long-outage table (its draws share it)."""
    mission_s = select(samples, samples["mission"] == mission)
    long = long_outages(newest_imu(mission_s, per), max_s)
    draws = int(table["draw"].max()) + 1 if "draw" in table else 1
    t_s = np.tile(long["t_s"], draws)
    if len(t_s) != len(table) or not np.allclose(t_s, table["t_s"].to_numpy()):
        raise InputError(f"the long-outage table of {mission} is not of the dataset's outages; rerun the train stage")
    imu = np.asarray(long["imu"], np.float64)
    return np.tile(imu.reshape(-1, max_s, per, imu.shape[2]), (draws, 1, 1, 1))


def tracks(
    table: pd.DataFrame,
    imu: np.ndarray,
    kf: KalmanFilter,
    truth: np.ndarray,
    methods: list[str],
    attitude: np.ndarray | None = None,
    adaptive: bool = True,
) -> dict:
    """Return per track (INS, DVL, every method of `methods`) its EKF's position error (K, L, 3), its position
    covariance (K, L, 3, 3), its velocity error (K, L, 3) and its speed error |v| - |v_true| (K, L) on one
    long-outage table; `attitude` (K, L, 3): the roll, pitch and yaw that rotate each step's velocity, the table's
    GT attitude when None; `adaptive`: navigate.adaptive."""
    if not set(columns(KF) + std_columns(KF)) <= set(table.columns):
        raise InputError("a long-outage table without the Kalman filter's forecast and sigma; rerun the train stage")
    v_kf, s_kf = by_outage(table, columns(KF)), by_outage(table, std_columns(KF))
    v_true = by_outage(table, true_columns())
    if attitude is None:
        attitude = by_outage(table, ["gt_roll", "gt_pitch", "gt_yaw"])
    rotation = rotation_nb(*np.moveaxis(attitude, -1, 0))
    dt_s = by_outage(table, ["dt_s"])[..., 0]
    aiding = {INS: None, DVL: (v_true, np.broadcast_to(np.asarray(kf.r), v_true.shape))}
    aiding.update({m: (by_outage(table, columns(m)), by_outage(table, std_columns(m)) ** 2) for m in methods})
    out = {}
    for name, aid in aiding.items():
        z, z_var = aid if aid is not None else (None, None)
        p, P, v, _ = navigate(
            kf, v_kf[:, 0], s_kf[:, 0] ** 2, imu, rotation, dt_s, z, z_var, white=name == DVL, adaptive=adaptive
        )
        speed_error = np.linalg.norm(v, axis=2) - np.linalg.norm(v_true, axis=2)
        out[name] = {"error": p - truth, "cov": P, "v_error": v - v_true, "speed_error": speed_error}
    return out


def mission_tracks(
    table: pd.DataFrame,
    samples: dict,
    gt: tuple[np.ndarray, np.ndarray],
    kf: KalmanFilter,
    methods: list[str],
    offsets: ClockOffsets = AS_STAMPED,
    gt_attitude_track: tuple[np.ndarray, np.ndarray] | None = None,
    adaptive: bool = True,
) -> tuple[dict, np.ndarray]:
    """Return `tracks` of one fold's long-outage table and the GT position (K, L, 3) they are scored against, the
    GT read `offsets` later than the DVL's clock: its position from `gt` (times, latitude, longitude, altitude),
    its attitude from `gt_attitude_track` (times, roll, pitch, unwrapped yaw), needed for an attitude offset;
    `adaptive`: navigate.adaptive."""
    L = int(table["step"].max())
    imu = outage_imu(samples, str(table["mission"].iloc[0]), L, kf.per, table)
    t = table["t_s"].to_numpy(np.float64)
    first = by_outage(table, ["t_s", "dt_s"])[:, 0]
    t0 = np.repeat(first[:, 0] - first[:, 1], L)  # the last DVL epoch before each outage
    truth = local_ned(*gt, t + offsets.position_s, t0 + offsets.position_s).reshape(-1, L, 3)
    attitude = None  # the table's GT attitude: the GT's at each epoch as stamped, 6 decimals
    if gt_attitude_track is not None:
        attitude = interpolated(t + offsets.attitude_s, *gt_attitude_track).reshape(-1, L, 3)
    elif offsets.attitude_s != 0:
        raise ValueError("an attitude offset needs the GT attitude track")
    return tracks(table, imu, kf, truth, methods, attitude, adaptive), truth


def read_gt_attitude(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Return an ingested mission's DVL epochs' times (T,) and GT attitude (T, 3), the yaw unwrapped."""
    table = pd.read_parquet(path, columns=["t_s", "gt_roll", "gt_pitch", "gt_yaw"])
    return table["t_s"].to_numpy(np.float64), gt_attitude(table)


def fold_offsets(ingested_dir: Path, max_s: float) -> dict[str, dict[str, tuple[np.ndarray, int] | None]]:
    """Return every ingested mission's clock `misfit_surface`, by mission, for `offsets_without`."""
    return {p.stem: misfit_surface(p, max_s) for p in sorted(Path(ingested_dir).glob("*.parquet"))}


def offsets_without(surfaces: dict, test_mission: str, max_s: float) -> tuple[ClockOffsets, dict]:
    """Return the clock offsets measured on every mission but a fold's test mission, and what navigation.json says
    of them: the offsets and the RMS misfit of those missions' DVL to the GT velocity as stamped and as read."""
    others = {m: s for m, s in surfaces.items() if m != test_mission}
    offsets = clock_offsets(others, max_s)
    misfit = {"as_stamped": rms_misfit(others, max_s, AS_STAMPED), "as_read": rms_misfit(others, max_s, offsets)}
    return offsets, {"attitude_s": offsets.attitude_s, "position_s": offsets.position_s, "dvl_misfit_mps": misfit}


def track_scores(t: dict[str, np.ndarray], lengths: tuple[int, ...]) -> dict:
    """Return one track's position, velocity and NEES scores per outage length over its pooled outages, and its
    RMS horizontal position error and speed RMSE at every step. The NEES bounds are those of the mean over the
    rows' effective number of independent outages (`t["outage"]`, each row's): a row's noise draws and seeds
    share its outage's dynamics, so they are no independent runs of the filter."""
    horizontal = np.linalg.norm(t["error"][..., :2], axis=2)  # (K, L)
    nees = horizontal_nees(t["error"], t["cov"])
    v2 = np.sum(t["v_error"] ** 2, axis=2)
    independent = {L: float(effective_count(nees[:, [L - 1]], t["outage"])[0]) for L in lengths}
    out = {
        str(L): {
            "final_m": float(np.sqrt(np.mean(horizontal[:, L - 1] ** 2))),
            "rms_m": float(np.sqrt(np.mean(horizontal[:, :L] ** 2))),
            "final_pct": float(100 * np.mean(horizontal[:, L - 1] / np.maximum(t["distance"][:, L - 1], 1e-9))),
            "velocity_rmse_mps": float(np.sqrt(np.mean(v2[:, :L]))),
            "nees": float(np.mean(nees[:, L - 1])),
            **({"nees_raw": float(np.mean(t["nees_raw"][:, L - 1]))} if "nees_raw" in t else {}),
            "nees_bounds": nees_bounds(independent[L]),
            "outages": len(horizontal),
            "independent_outages": independent[L],
        }
        for L in lengths
    }
    curves = {"curve_m": np.sqrt(np.mean(horizontal**2, axis=0)).tolist()}
    curves["speed_rmse_mps"] = np.sqrt(np.mean(t["speed_error"] ** 2, axis=0)).tolist()  # as the horizon's methods'
    return {**out, **curves}


def travelled(truth: np.ndarray) -> np.ndarray:
    """Return the horizontal distance travelled (K, L) from each outage's start to each step [m]."""
    steps = np.diff(np.concatenate([np.zeros_like(truth[:, :1]), truth], axis=1)[..., :2], axis=1)
    return np.cumsum(np.linalg.norm(steps, axis=2), axis=1)


def run_table(horizon_dir: Path, validation_dir: Path, fold: str, name: str, suffix: str = "") -> tuple:
    """Return one run's long-outage table (`suffix` ".validation": its validation missions') and its Kalman filter;
    raise InputError naming a missing file."""
    path = Path(horizon_dir) / fold / f"{name}{suffix}.csv"
    scores_path = Path(validation_dir) / fold / f"{name}.validation.json"
    for p in (path, scores_path):
        if not p.exists():
            raise InputError(f"{p}: missing; run the train stage (dvc repro train) for fold {fold}")
    constants = read_json(scores_path).get("kf")
    if constants is None:
        raise InputError(f"{scores_path}: no Kalman filter constants; rerun the train stage")
    return pd.read_csv(path), KalmanFilter.from_dict(constants)


def run_methods(table: pd.DataFrame, network: str, first: bool) -> tuple[list[str], list[str]]:
    """Return the seeded methods of a run's table and every method its EKF is aided by: the first run's also MA's
    and MA-turn's (no model changes them)."""
    seeded = [m for m in SEEDED[network] if set(std_columns(m)) <= set(table.columns)]
    others = [m for m in (MA, MA_TURN) if set(std_columns(m)) <= set(table)] if first else []
    return seeded, [*seeded, *others]


def table_nees(
    table: pd.DataFrame,
    kf: KalmanFilter,
    samples: dict,
    ingested_dir: Path,
    methods: list[str],
    offsets: ClockOffsets,
    adaptive: bool,
) -> tuple[dict[str, list[np.ndarray]], list[np.ndarray]]:
    """Return per track (INS, DVL, every method of `methods`) the horizontal NEES (K, L) of its EKF through each
    mission's long outages in a long-outage table, a mission after another, and each such part's outage (K,), named
    "mission:outage" (its noise draws share it); `adaptive`: navigate.adaptive."""
    nees: dict[str, list[np.ndarray]] = {}
    outages = []
    for mission, rows in table.groupby("mission", sort=False):
        ingested = Path(ingested_dir) / f"{mission}.parquet"
        *gt, _ = gt_track(ingested)
        rows = rows.reset_index(drop=True)
        out, _ = mission_tracks(rows, samples, gt, kf, methods, offsets, read_gt_attitude(ingested), adaptive)
        for track, t in out.items():
            nees.setdefault(track, []).append(horizontal_nees(t["error"], t["cov"]))
        outages.append(outage_names(rows))
    return nees, outages


def outage_names(table: pd.DataFrame) -> np.ndarray:
    """Return the outage (K,) of every outage x draw of a long-outage table (`by_outage`'s rows), named
    "mission:outage": its noise draws, and any other run's rows of it, share the name."""
    first = table.iloc[:: int(table["step"].max())]  # each outage x draw's first step
    return (first["mission"].astype(str) + ":" + first["outage"].astype(int).astype(str)).to_numpy()


def nees_scales(
    horizon_dir: Path,
    validation_dir: Path,
    ingested_dir: Path,
    samples: dict,
    fold: str,
    runs: list[tuple[str, str]],
    offsets: ClockOffsets,
    adaptive: bool,
) -> dict[str, np.ndarray]:
    """Return per track the scale (L,) of its position covariance at each step: `mean_scale` of the horizontal NEES
    of its EKF through the fold's validation missions' long outages, pooled over the fold's runs (a run's outage is
    the same outage as another run's)."""
    nees: dict[str, list[np.ndarray]] = {}
    outages: dict[str, list[np.ndarray]] = {}
    for i, (network, name) in enumerate(runs):
        table, kf = run_table(horizon_dir, validation_dir, fold, name, ".validation")
        seeded, methods = run_methods(table, network, i == 0)
        parts, names = table_nees(table, kf, samples, ingested_dir, methods, offsets, adaptive)
        for track, values in parts.items():
            if i == 0 or track in seeded:
                nees.setdefault(track, []).extend(values)
                outages.setdefault(track, []).extend(names)
    return {t: mean_scale(parts, outages[t]) for t, parts in nees.items()}


def navigation(
    horizon_dir: Path,
    validation_dir: Path,
    ingested_dir: Path,
    samples: dict,
    folds: list[str],
    seeds: list[int],
    paper_seeds: list[int],
    cfg: NavigateConfig,
) -> dict:
    """Return the navigation scores of every fold's long outages (module docstring), the plan view of the first
    fold's first outage, the position error against time of every track and each fold's `nees_scales`."""
    runs = [(MODEL, run_name(s)) for s in seeds] + [(PAPER, run_name(s, "paper")) for s in paper_seeds]
    pooled, plan, swapped, clocks, scales = {}, None, [], {}, {}
    surfaces = fold_offsets(ingested_dir, cfg.max_clock_offset_s)
    for fold in folds:
        offsets, clocks[fold] = offsets_without(surfaces, fold, cfg.max_clock_offset_s)
        fold_scales = nees_scales(horizon_dir, validation_dir, ingested_dir, samples, fold, runs, offsets, cfg.adaptive)
        scales[fold] = {t: s.tolist() for t, s in fold_scales.items()}
        for i, (network, name) in enumerate(runs):
            table, kf = run_table(horizon_dir, validation_dir, fold, name)
            seeded, methods = run_methods(table, network, i == 0)
            ingested = Path(ingested_dir) / f"{table['mission'].iloc[0]}.parquet"
            *gt, turned = gt_track(ingested)
            if turned and i == 0:
                swapped.append(fold)
            attitude = read_gt_attitude(ingested)
            out, truth = mission_tracks(table, samples, gt, kf, methods, offsets, attitude, cfg.adaptive)
            out = calibrated(out, fold_scales)
            if i > 0:
                out = {m: out[m] for m in seeded}
            elif plan is None:
                plan = plan_view(out, truth, fold)
            add_tracks(pooled, out, truth, outage_names(table))
    return {
        **pooled_scores(pooled, cfg.outage_s),
        "plan": plan,
        "gt_position_swapped": swapped,  # missions whose GT latitude and longitude were labelled the other way
        "gt_clocks": clocks,  # per fold: how much later the GT attitude and position were read [s], and why
        "nees_scales": scales,  # per fold and track: the position covariance's scale at each step
        "adaptive": cfg.adaptive,  # the aided filters' covariance scaled by their innovations (navigate.adaptive)
    }


def add_tracks(pooled: dict[str, list[dict]], out: dict, truth: np.ndarray, outage: np.ndarray) -> None:
    """Append one table's tracks (`tracks`), the distance travelled along their outages and each row's outage
    (`outage_names`) to `pooled`."""
    for track, values in out.items():
        pooled.setdefault(track, []).append({**values, "distance": travelled(truth), "outage": outage})


def pooled_scores(pooled: dict[str, list[dict]], outage_s: tuple[int, ...]) -> dict:
    """Return the outage lengths, the steps and every track's `track_scores` over all its outages, in report order."""
    merged = {t: {k: np.concatenate([v[k] for v in parts]) for k in parts[0]} for t, parts in pooled.items()}
    order = [m for m in (MODEL, COMBINED, TURNED, PAPER, MA, MA_TURN, INS, DVL) if m in merged]
    return {
        "outage_s": list(outage_s),
        "steps": list(range(1, merged[INS]["error"].shape[1] + 1)),
        "tracks": {t: track_scores(merged[t], outage_s) for t in order},
    }


def plan_view(out: dict, truth: np.ndarray, fold: str) -> dict:
    """Return the first outage's GT path and the PLAN tracks with their horizontal position covariances."""
    view = {"fold": fold, "truth": truth[0, :, :2].tolist(), "tracks": {}}
    for name in PLAN:
        if name in out:
            view["tracks"][name] = {
                "position": (truth[0, :, :2] + out[name]["error"][0, :, :2]).tolist(),
                "cov": out[name]["cov"][0, :, :2, :2].tolist(),
            }
    return view
