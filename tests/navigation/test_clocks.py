"""The GT's clock against the DVL's: offsets that a mission's GT was logged late by are measured back, none where
there are none, and an offset beyond the bound searched is refused in one line."""

import numpy as np
import pandas as pd
import pytest

from stbeamsnet.errors import InputError
from stbeamsnet.frames import rotation_nb
from stbeamsnet.navigation.clocks import ClockOffsets, clock_offsets, misfit_surface, rms_misfit


def mission(path, attitude_late_s: float, position_late_s: float, seed: int = 0, noise_mps: float = 0.01) -> None:
    """Write an ingested mission of a vehicle weaving at 2 m/s (a yaw rate up to 0.1 rad/s, surging and swaying)
    whose GT attitude is logged attitude_late_s and GT velocity position_late_s after the vehicle's."""
    rng = np.random.default_rng(seed)
    t = np.arange(1.0, 301.0)

    def yaw(x):
        return 1.0 + 0.8 * np.sin(x / 11.0) + 0.3 * np.sin(x / 4.3 + seed)

    def roll_pitch(x):
        return 0.05 * np.sin(x / 7.0), 0.03 * np.cos(x / 5.0)

    def body(x):
        return np.stack([2.0 + 0.3 * np.sin(x / 9.0), 0.3 * np.cos(x / 6.0), 0.02 * np.sin(x / 3.0)], axis=1)

    def ned(x):
        return np.einsum("nij,nj->ni", rotation_nb(*roll_pitch(x), yaw(x)), body(x))

    dvl = body(t) + rng.normal(0, noise_mps, (len(t), 3))
    roll, pitch = roll_pitch(t - attitude_late_s)
    v = ned(t - position_late_s)
    gt_yaw = (yaw(t - attitude_late_s) + np.pi) % (2 * np.pi) - np.pi  # logged wrapped, as an INS writes it
    columns = {"t_s": t, "dvl_x": dvl[:, 0], "dvl_y": dvl[:, 1], "dvl_z": dvl[:, 2], "dvl_valid": True}
    columns.update({"gt_vn": v[:, 0], "gt_ve": v[:, 1], "gt_roll": roll, "gt_pitch": pitch, "gt_yaw": gt_yaw})
    pd.DataFrame(columns).to_parquet(path)


def test_the_offsets_the_gt_was_logged_late_by_are_measured(tmp_path):
    for k in range(3):
        mission(tmp_path / f"M{k}.parquet", 1.9, 0.9, seed=k)
    surfaces = {p.stem: misfit_surface(p, 3.0) for p in sorted(tmp_path.glob("*.parquet"))}
    offsets = clock_offsets(surfaces, 3.0)
    assert offsets == ClockOffsets(attitude_s=1.9, position_s=0.9, missions=("M0", "M1", "M2"))
    # Read at those offsets the DVL agrees with the GT to its noise (0.01 m/s per axis); as stamped it does not.
    assert rms_misfit(surfaces, 3.0, offsets) < 0.02 < 0.1 < rms_misfit(surfaces, 3.0, ClockOffsets())


def test_a_gt_on_the_dvls_clock_gets_no_offset_and_a_mission_without_gt_velocity_none_at_all(tmp_path):
    mission(tmp_path / "M0.parquet", 0.0, 0.0)
    pd.read_parquet(tmp_path / "M0.parquet").drop(columns=["gt_vn"]).to_parquet(tmp_path / "M1.parquet")
    surfaces = {p.stem: misfit_surface(p, 2.0) for p in sorted(tmp_path.glob("*.parquet"))}
    assert surfaces["M1"] is None
    assert clock_offsets(surfaces, 2.0) == ClockOffsets(0.0, 0.0, ("M0",))
    assert clock_offsets({"M1": None}, 2.0) == ClockOffsets()  # nothing to measure on: the GT as stamped


def test_an_offset_beyond_the_bound_searched_is_refused_in_one_line(tmp_path):
    mission(tmp_path / "M0.parquet", 1.9, 0.9)
    expected = r"^the GT attitude and position fit the DVL best \+1\.0 and [+-]\d\.\d s later, at the bound of "
    with pytest.raises(InputError, match=expected + r"navigate.max_clock_offset_s=1.0 \(missions M0\): raise it"):
        clock_offsets({"M0": misfit_surface(tmp_path / "M0.parquet", 1.0)}, 1.0)
