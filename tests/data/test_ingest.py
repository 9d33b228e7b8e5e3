"""Tests of raw-log reading, validation and alignment (stbeamsnet.data.ingest)."""

import bisect
import csv
import hashlib
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from stbeamsnet.data.ingest import (
    WINDOW_CHANNELS,
    IngestConfig,
    ignored,
    imu_window_array,
    ingest,
    read_mission,
    window_columns,
)
from stbeamsnet.data.rawfiles import DVL_COLUMNS, GT_COLUMNS, IMU_COLUMNS, list_missions
from stbeamsnet.errors import ConfigError, RawLogError

# The synthetic missions' DVL vectors do not follow their IMU (a linear ramp each), so no step-bias test on them;
# the real logs are read with every test.
INGEST = IngestConfig(bias_alpha=0.0)
REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "snapir-akit"

DVL_DT_S = 1.0025  # like the real export: DVL epochs do not fall on the 100 Hz IMU grid
IMU_DT_S = 0.0100003
YAW_RATE_RADPS = 0.05
YAW0_RAD = 2 * math.pi - 0.31  # GT yaw wraps at t = 6.2 s, inside the GT interval [5.8, 6.5] s


def imu_truth(t):
    """Return (len(t), 6) IMU values, linear in time so that linear interpolation is exact (and no channel frozen)."""
    return np.column_stack(
        [0.02 * t - 0.1, 0.05 - 0.01 * t, -9.8 + 0.001 * t, 0.001 * t, -0.002 * t, YAW_RATE_RADPS + 1e-5 * (t - 10)]
    )


def gt_truth(t):
    """Return (len(t), 9) GT values; yaw turns at YAW_RATE_RADPS and wraps into [0, 2 pi)."""
    yaw = np.mod(YAW0_RAD + YAW_RATE_RADPS * t, 2 * math.pi)
    return np.column_stack(
        [
            0.5733 + 1e-7 * t,
            0.609 - 1e-7 * t,
            -10 - 0.01 * t,
            1.5 + 0 * t,
            0.2 + 0.001 * t,
            0 * t,
            0.01 + 0 * t,
            -0.02 + 0 * t,
            yaw,
        ]
    )


def dvl_truth(t):
    return np.column_stack([1.5 + 0.01 * t, 0.2 - 0.005 * t, 0.01 + 0 * t])


def write_mission(root, k=1, n_dvl=20, imu_dt_s=IMU_DT_S, drop_imu=(), jitter_s=0.0):
    """Write a small, valid TrajectoryK folder under root and return it."""
    folder = Path(root) / f"Trajectory{k}"
    folder.mkdir(parents=True)
    t_dvl = np.arange(n_dvl) * DVL_DT_S
    t_imu = np.linspace(0.0, t_dvl[-1], int(round(t_dvl[-1] / imu_dt_s)) + 1)
    if jitter_s:
        inner = t_imu[1:-1] + np.random.default_rng(0).uniform(-jitter_s, jitter_s, len(t_imu) - 2)
        t_imu = np.concatenate([[t_imu[0]], inner, [t_imu[-1]]])
    t_imu = np.delete(t_imu, list(drop_imu))
    t_gt = np.arange(-0.5, t_dvl[-1] + 1.0, 0.7)
    for kind, cols, t, f in (
        ("IMU", IMU_COLUMNS, t_imu, imu_truth),
        ("DVL", DVL_COLUMNS, t_dvl, dvl_truth),
        ("GT", GT_COLUMNS, t_gt, gt_truth),
    ):
        pd.DataFrame(np.column_stack([t, f(t)]), columns=cols).to_csv(folder / f"{kind}_trajectory{k}.csv", index=False)
    return folder


def lines(path):
    return Path(path).read_text().splitlines()


def write_lines(path, rows):
    Path(path).write_text("\n".join(rows) + "\n")


def set_cell(path, line, col, value):
    """Replace the cell in column `col` of 1-based `line` of a CSV file."""
    rows = lines(path)
    fields = rows[line - 1].split(",")
    fields[col] = value
    rows[line - 1] = ",".join(fields)
    write_lines(path, rows)


def cut_line(path, line, n_fields):
    """Keep the first n_fields fields of 1-based `line` of a CSV file."""
    rows = lines(path)
    rows[line - 1] = ",".join(rows[line - 1].split(",")[:n_fields])
    write_lines(path, rows)


def scale_columns(path, cols, factor):
    df = pd.read_csv(path)
    df.iloc[:, cols] *= factor
    df.to_csv(path, index=False)


# ---------------------------------------------------------------- good input


def test_window_columns_are_channel_major_and_zero_padded():
    names = window_columns(100)
    assert len(names) == 600
    assert names[:2] == ["acc_x_00", "acc_x_01"] and names[99] == "acc_x_99"
    assert names[100] == "acc_y_00" and names[-1] == "gyro_z_99"
    assert window_columns(1000)[0] == "acc_x_000" and window_columns(10)[9] == "acc_x_09"


@pytest.mark.parametrize("drop_imu, jitter_s", [((), 0.0), ((150, 151, 700), 0.002)])
def test_read_mission_resamples_imu_by_timestamp(tmp_path, drop_imu, jitter_s):
    folder = write_mission(tmp_path, n_dvl=20, drop_imu=drop_imu, jitter_s=jitter_s)
    table = read_mission(folder, INGEST)

    t_dvl = np.arange(20) * DVL_DT_S
    assert len(table) == 19 and list(table["epoch"]) == list(range(1, 20))
    assert table["epoch"].dtype == np.int64
    assert (table.drop(columns=["epoch", "dvl_valid", "dvl_fault"]).dtypes == np.float64).all()
    assert table["dvl_valid"].dtype == bool and table["dvl_valid"].all() and (table["dvl_fault"] == "").all()
    np.testing.assert_array_equal(table["t_s"], t_dvl[1:])
    np.testing.assert_allclose(table[["dvl_x", "dvl_y", "dvl_z"]], dvl_truth(t_dvl[1:]), atol=1e-12)

    # Instants t_{k-1} + (j+1) (t_k - t_{k-1}) / 100; the channels are linear in t, so exact.
    tau = t_dvl[:-1, None] + np.arange(1, 101)[None, :] / 100 * DVL_DT_S
    imu = imu_window_array(table, 100)
    assert imu.shape == (19, 100, 6)
    np.testing.assert_allclose(imu, imu_truth(tau.ravel()).reshape(19, 100, 6), atol=1e-9)
    np.testing.assert_array_equal(table["acc_x_99"], imu[:, 99, 0])  # last instant is t_k itself


def test_read_mission_interpolates_gt_and_unwraps_yaw(tmp_path):
    table = read_mission(write_mission(tmp_path), INGEST)
    t = table["t_s"].to_numpy()
    want = gt_truth(t)
    gt_cols = ["gt_lon", "gt_lat", "gt_alt", "gt_vn", "gt_ve", "gt_vd", "gt_roll", "gt_pitch"]
    np.testing.assert_allclose(table[gt_cols], want[:, :8], rtol=0, atol=1e-9)
    # Epoch 6 (t = 6.015 s) lies between GT rows at 5.8 s (yaw ~6.27) and 6.5 s (yaw ~0.015):
    # interpolating the wrapped angle would give ~3.1 rad.
    yaw = table["gt_yaw"].to_numpy()
    assert abs(yaw[5] - want[5, 8]) < 1e-9 and yaw[5] > 6.2
    assert ((yaw >= 0) & (yaw < 2 * math.pi)).all()
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - want[:, 8]))), 0, atol=1e-9)


def test_interval_sample_counts_vary_yet_window_is_fixed(tmp_path):
    folder = write_mission(tmp_path, drop_imu=(150,))
    t_imu = pd.read_csv(folder / "IMU_trajectory1.csv")["Time [s]"].to_numpy()
    counts = np.diff(np.searchsorted(t_imu, np.arange(20) * DVL_DT_S, side="right"))
    assert {99, 100, 101} <= set(counts.tolist())  # drift adds a sample now and then, a dropped row removes one
    assert imu_window_array(read_mission(folder, INGEST), 100).shape == (19, 100, 6)


def test_imu_window_array_follows_window_channels(tmp_path):
    table = read_mission(write_mission(tmp_path), IngestConfig(window=50, window_tolerance=2.0, bias_alpha=0.0))
    arr = imu_window_array(table, 50)
    assert arr.shape == (19, 50, 6)
    for c, ch in enumerate(WINDOW_CHANNELS):
        np.testing.assert_array_equal(arr[:, 7, c], table[f"{ch}_07"])


def test_list_missions_sorts_numerically_and_ignores_other_entries(tmp_path):
    for k in (10, 2, 1):
        (tmp_path / f"Trajectory{k}").mkdir()
    (tmp_path / "notes").mkdir()
    (tmp_path / "README.md").write_text("x")
    (tmp_path / "Trajectory3.zip").write_text("x")
    assert list_missions(tmp_path) == [(f"Trajectory{k}", tmp_path / f"Trajectory{k}") for k in (1, 2, 10)]


def file_state(root):
    return {
        p: (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns) for p in sorted(Path(root).rglob("*.csv"))
    }


def test_ingest_writes_tables_and_leaves_raw_untouched(tmp_path):
    raw = tmp_path / "raw"
    for k in (2, 1):
        write_mission(raw, k=k)
    for p in raw.rglob("*.csv"):
        p.chmod(0o444)  # read-only raw files must be enough
    before = file_state(raw)
    out = tmp_path / "out"
    out.mkdir()
    (out / "stale.parquet").write_text("old")

    assert list(ingest(raw, out, INGEST)) == ["Trajectory1", "Trajectory2"]
    assert sorted(p.name for p in out.iterdir()) == ["Trajectory1.parquet", "Trajectory2.parquet"]
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "Trajectory2.parquet"), read_mission(raw / "Trajectory2", INGEST)
    )
    assert file_state(raw) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "raw"]  # no temporary folder left
    assert out.stat().st_mode == raw.stat().st_mode  # usual permissions, not a private temp folder's


def test_ingest_failure_leaves_old_output_intact(tmp_path):
    raw = tmp_path / "raw"
    write_mission(raw, k=1)
    bad = write_mission(raw, k=2)
    set_cell(bad / "DVL_trajectory2.csv", 5, 1, "oops")
    out = tmp_path / "out"
    out.mkdir()
    (out / "Trajectory1.parquet").write_text("previous run")

    with pytest.raises(RawLogError, match="non-numeric value 'oops'"):
        ingest(raw, out, INGEST)
    assert [p.name for p in out.iterdir()] == ["Trajectory1.parquet"]
    assert (out / "Trajectory1.parquet").read_text() == "previous run"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "raw"]

    with pytest.raises(RawLogError):
        ingest(raw, tmp_path / "fresh", INGEST)
    assert not (tmp_path / "fresh").exists()


def test_ingest_refuses_to_replace_the_raw_folder(tmp_path):
    write_mission(tmp_path, k=1)
    with pytest.raises(RawLogError) as err:
        ingest(tmp_path, tmp_path, INGEST)
    assert str(err.value) == f"{tmp_path}: output folder would replace the raw folder {tmp_path}"
    assert (tmp_path / "Trajectory1" / "IMU_trajectory1.csv").exists()


# ---------------------------------------------------------------- bad input, one message each


def mutate_truncate_last(f):
    p = f / "IMU_trajectory1.csv"
    rows = lines(p)
    rows[-1] = ",".join(rows[-1].split(",")[:3])
    Path(p).write_text("\n".join(rows))  # cut mid-file: no final newline


def mutate_drop_column(f, col):
    p = f / "IMU_trajectory1.csv"
    write_lines(p, [",".join(x for i, x in enumerate(r.split(",")) if i != col) for r in lines(p)])


def mutate_add_column(f):
    p = f / "DVL_trajectory1.csv"
    rows = lines(p)
    write_lines(p, [rows[0] + ",Temp [C]"] + [r + ",12.5" for r in rows[1:]])


def mutate_header(f, name, old, new):
    p = f / name
    rows = lines(p)
    rows[0] = rows[0].replace(old, new)
    write_lines(p, rows)


def mutate_delete_lines(f, name, first, last):
    p = f / name
    rows = lines(p)
    write_lines(p, rows[: first - 1] + rows[last:])


def mutate_insert_line(f, name, line, text):
    p = f / name
    rows = lines(p)
    write_lines(p, rows[: line - 1] + [text] + rows[line - 1 :])


def mutate_time(f, name, line, value):
    set_cell(f / name, line, 0, value)


def mutate_shift_gt(f, shift_s):
    p = f / "GT_trajectory1.csv"
    df = pd.read_csv(p)
    df["Time [s]"] += shift_s
    df.to_csv(p, index=False)


def rename(f, old, new):
    (f / old).rename(f / new)


IMU1, DVL1, GT1 = "IMU_trajectory1.csv", "DVL_trajectory1.csv", "GT_trajectory1.csv"
IMU_HEADER = ",".join(IMU_COLUMNS)
DVL_HEADER = ",".join(DVL_COLUMNS)

# (id, mutation of a valid Trajectory1 folder, file the message names, expected message after "<path>: ")
BAD = [
    ("missing file", lambda f: (f / GT1).unlink(), GT1, "file missing"),
    (
        "misnamed case",
        lambda f: rename(f, IMU1, "imu_trajectory1.csv"),
        IMU1,
        "file missing (found imu_trajectory1.csv; names are case-sensitive)",
    ),
    (
        "file for another K",
        lambda f: rename(f, DVL1, "DVL_trajectory4.csv"),
        "DVL_trajectory4.csv",
        "file is named for another mission; Trajectory1 expects DVL_trajectory1.csv",
    ),
    (
        "stray file for another K",
        lambda f: (f / "GT_trajectory2.csv").write_text("x"),
        "GT_trajectory2.csv",
        "file is named for another mission; Trajectory1 expects GT_trajectory1.csv",
    ),
    ("empty file", lambda f: (f / DVL1).write_text(""), DVL1, "empty file (no header line)"),
    ("header only", lambda f: (f / DVL1).write_text(DVL_HEADER + "\n"), DVL1, "header only, no data rows"),
    (
        "blank first line",
        lambda f: mutate_insert_line(f, DVL1, 1, ""),
        DVL1,
        "line 1: empty line where the header should be",
    ),
    (
        "no header",
        lambda f: mutate_delete_lines(f, DVL1, 1, 1),
        DVL1,
        f"line 1: no header, the first line is data; expected {DVL_HEADER}",
    ),
    ("missing column", lambda f: mutate_drop_column(f, 2), IMU1, "line 1: missing column 'ACC Y [m/s^2]'"),
    (
        "misspelt column",
        lambda f: mutate_header(f, IMU1, "ACC Y [m/s^2]", "ACC Y [m/s2]"),
        IMU1,
        "line 1: missing column 'ACC Y [m/s^2]' (found 'ACC Y [m/s2]')",
    ),
    (
        "duplicate column",
        lambda f: mutate_header(f, DVL1, "DVL Z [m/s]", "DVL Y [m/s]"),
        DVL1,
        "line 1: column 'DVL Y [m/s]' appears twice",
    ),
    (
        "non-numeric cell",
        lambda f: set_cell(f / IMU1, 5, 1, "abc"),
        IMU1,
        "line 5: non-numeric value 'abc' in column 'ACC X [m/s^2]'",
    ),
    (
        "decimal comma",
        lambda f: set_cell(f / DVL1, 4, 2, '"0,25"'),
        DVL1,
        "line 4: non-numeric value '0,25' in column 'DVL Y [m/s]'",
    ),
    ("empty cell", lambda f: set_cell(f / IMU1, 9, 6, ""), IMU1, "line 9: empty cell in column 'GYRO Z [rad/s]'"),
    ("NaN cell", lambda f: set_cell(f / GT1, 3, 4, "nan"), GT1, "line 3: NaN in column 'V North [m/s]'"),
    (
        "NA cell",
        lambda f: set_cell(f / GT1, 3, 4, "NA"),
        GT1,
        "line 3: non-numeric value 'NA' in column 'V North [m/s]'",
    ),
    (
        "inf cell",
        lambda f: set_cell(f / GT1, 7, 3, "inf"),
        GT1,
        "line 7: infinite value 'inf' in column 'Altitude [m]'",
    ),
    (
        "DVL line cut short",
        lambda f: cut_line(f / DVL1, 7, 2),  # pandas reads the missing cells as NaN: still refused
        DVL1,
        "line 7: truncated line: 2 of 4 fields",
    ),
    ("truncated last line", mutate_truncate_last, IMU1, "line 1907: truncated line: 3 of 7 fields"),
    ("blank line inside", lambda f: mutate_insert_line(f, DVL1, 6, ""), DVL1, "line 6: empty line"),
    ("too many fields", lambda f: set_cell(f / IMU1, 12, 6, "0.05,0.1"), IMU1, "line 12: 8 fields, the header has 7"),
    (
        "duplicated timestamp",
        lambda f: mutate_time(f, DVL1, 6, lines(f / DVL1)[4].split(",")[0]),
        DVL1,
        "line 6: time 3.0075 s duplicates the previous row's 3.0075 s; timestamps must increase",
    ),
    (
        "timestamp going back",
        lambda f: mutate_time(f, DVL1, 6, "3.0"),
        DVL1,
        "line 6: time 3 s is before the previous row's 3.0075 s; timestamps must increase",
    ),
    (
        "IMU clock gap",
        lambda f: mutate_delete_lines(f, IMU1, 302, 311),
        IMU1,
        "line 302: IMU clock gap of 0.11 s after t = 2.98961 s exceeds max_imu_gap_s=0.05",
    ),
    (
        "acc in g",
        lambda f: scale_columns(f / IMU1, [1, 2, 3], 1 / 9.80665),
        IMU1,
        "mean |ACC| is 0.9985, expected about 9.8 m/s^2 (between 8.8 and 10.8); is the accelerometer in g or mg?",
    ),
    (
        "gyro spike in deg/s",
        lambda f: set_cell(f / IMU1, 40, 4, "57.3"),
        IMU1,
        "line 40: |GYRO X [rad/s]| = 57.3 exceeds gyro_max_radps=5.0; is the gyro in deg/s?",
    ),
    (
        "gyro in deg/s",
        lambda f: scale_columns(f / IMU1, [4, 5, 6], 180 / math.pi),
        IMU1,
        "lines 3-1907: RMS of GYRO Z [rad/s] over t = 0 .. 19.0475 s is 57.3 times the RMS GT yaw rate "
        "(allowed 0.1 .. 10.0); is the channel in deg/s?",
    ),
    (
        "DVL in cm/s",
        lambda f: scale_columns(f / DVL1, [1, 2, 3], 100),
        DVL1,
        "line 2: speed 151.3 exceeds speed_max_mps=10.0, which no AUV reaches; is the velocity in cm/s or mm/s?",
    ),
    (
        "GT velocity in mm/s",
        lambda f: scale_columns(f / GT1, [4, 5, 6], 1000),
        GT1,
        "line 2: speed 1513 exceeds speed_max_mps=10.0, which no AUV reaches; is the velocity in cm/s or mm/s?",
    ),
    (
        "GT latitude in degrees",
        lambda f: scale_columns(f / GT1, [2], 180 / math.pi),
        GT1,
        "line 2: Latitude [rad] = 34.8931 is outside [-1.571, 1.571]; is it in degrees?",
    ),
    (
        "GT roll in degrees",
        lambda f: set_cell(f / GT1, 8, 7, "12.0"),
        GT1,
        "line 8: Roll [rad] = 12 is outside [-3.142, 3.142]; is it in degrees?",
    ),
    (
        "DVL beyond IMU span",
        lambda f: mutate_delete_lines(f, IMU1, 1500, 1908),
        DVL1,
        "line 17: DVL time 15.0375 s is outside the IMU span [0, 14.968] s (IMU_trajectory1.csv)",
    ),
    (
        "DVL before GT span",
        lambda f: mutate_shift_gt(f, 2.0),
        DVL1,
        "line 2: DVL time 0 s is outside the GT span [1.5, 21.8] s (GT_trajectory1.csv)",
    ),
    (
        "GT and DVL disjoint",
        lambda f: mutate_shift_gt(f, 1000.0),
        DVL1,
        "DVL times [0, 19.0475] s and GT times [999.5, 1019.8] s (GT_trajectory1.csv) do not overlap",
    ),
    (
        "DVL dropout",
        lambda f: mutate_delete_lines(f, DVL1, 6, 7),
        DVL1,
        "line 6: interval (3.0075, 6.015] s of 3.0075 s holds 301 IMU samples, expected window=100 +- 20% "
        "(a DVL dropout or a doubled epoch?)",
    ),
]


@pytest.mark.parametrize("mutate, name, problem", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input_gets_one_line_message(tmp_path, mutate, name, problem):
    folder = write_mission(tmp_path)
    mutate(folder)
    with pytest.raises(RawLogError) as err:
        read_mission(folder, INGEST)
    message = str(err.value)
    assert "\n" not in message
    assert message == f"{folder / name}: {problem}"
    # The same error stops the whole stage, before anything is written.
    with pytest.raises(RawLogError):
        ingest(tmp_path, tmp_path.parent / f"{tmp_path.name}-out", INGEST)
    assert not (tmp_path.parent / f"{tmp_path.name}-out").exists()


def test_bad_input_that_needs_its_own_mission(tmp_path):
    few = write_mission(tmp_path / "a", n_dvl=5)
    with pytest.raises(RawLogError) as err:
        read_mission(few, INGEST)
    assert str(err.value) == f"{few / DVL1}: 5 DVL epochs, a mission needs at least min_epochs=10"

    slow = write_mission(tmp_path / "b", imu_dt_s=0.04)
    with pytest.raises(RawLogError) as err:
        read_mission(slow, INGEST)
    assert str(err.value) == (
        f"{slow / IMU1}: IMU at 24.99 Hz (median interval 0.04002 s) is outside the rates this model is fed from, "
        "ingest.imu_rate_range_hz = [40, 1000] Hz"
    )

    binary = write_mission(tmp_path / "c")
    with open(binary / DVL1, "ab") as f:
        f.write(b"20.0,1.0,\xff\xfe,0.1\n")
    with pytest.raises(RawLogError) as err:
        read_mission(binary, INGEST)
    assert str(err.value).startswith(f"{binary / DVL1}: not UTF-8 text")


def test_bad_folders(tmp_path):
    with pytest.raises(RawLogError) as err:
        list_missions(tmp_path / "nope")
    assert str(err.value) == f"{tmp_path / 'nope'}: raw folder does not exist"

    (tmp_path / "trajectory1").mkdir()  # lower case is not a mission folder
    with pytest.raises(RawLogError) as err:
        list_missions(tmp_path)
    assert str(err.value) == f"{tmp_path}: no mission folders named Trajectory{{k}} (k = 1, 2, ...; layout snapir)"

    (tmp_path / "Trajectory1").mkdir()
    (tmp_path / "Trajectory01").mkdir()
    with pytest.raises(RawLogError) as err:
        list_missions(tmp_path)
    assert str(err.value) == f"{tmp_path}: Trajectory01 and Trajectory1 are both mission 1"

    with pytest.raises(RawLogError) as err:
        read_mission(tmp_path / "Trajectory7", INGEST)
    assert str(err.value) == f"{tmp_path / 'Trajectory7'}: mission folder does not exist"

    with pytest.raises(RawLogError) as err:
        read_mission(tmp_path / "trajectory1", INGEST)
    assert str(err.value) == (
        f"{tmp_path / 'trajectory1'}: mission folder name is not Trajectory{{k}} (k = 1, 2, ...; layout snapir)"
    )


def test_crlf_and_byte_order_mark_are_read(tmp_path):
    folder = write_mission(tmp_path)
    for p in folder.iterdir():
        p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes().replace(b"\n", b"\r\n"))
    want = read_mission(write_mission(tmp_path / "plain"), INGEST)
    pd.testing.assert_frame_equal(read_mission(folder, INGEST), want)


def test_columns_beyond_the_layout_are_not_read_and_are_named(tmp_path):
    folder = write_mission(tmp_path)
    mutate_add_column(folder)  # a DVL temperature after the velocity
    p = folder / IMU1
    rows = lines(p)
    write_lines(p, [rows[0].replace("Time [s],", "status,Time [s],")] + ["ok," + r for r in rows[1:]])
    set_cell(p, 7, 0, "")  # an empty cell of an unread column is no error
    want = read_mission(write_mission(tmp_path / "plain"), INGEST)
    pd.testing.assert_frame_equal(read_mission(folder, INGEST), want)
    assert ignored(tmp_path) == "Trajectory1 IMU: status; Trajectory1 DVL: Temp [C]"
    assert ignored(tmp_path / "plain") == ""
    set_cell(folder / DVL1, 4, 2, "abc")  # a bad cell of a read column is still named, in its column
    with pytest.raises(RawLogError, match="line 4: non-numeric value 'abc' in column 'DVL Y"):
        read_mission(folder, INGEST)


def test_streams_that_end_a_sample_apart_are_trimmed_to_their_common_span_with_a_note(tmp_path):
    folder = write_mission(tmp_path)
    mutate_delete_lines(folder, IMU1, len(lines(folder / IMU1)), len(lines(folder / IMU1)))  # 10 ms short
    notes = []
    table = read_mission(folder, INGEST, notes)
    whole = read_mission(write_mission(tmp_path / "plain"), INGEST)
    pd.testing.assert_frame_equal(table, whole.iloc[:-1])  # the last DVL epoch left out, nothing else changed
    assert notes == [
        f"{folder / DVL1}: line 21: DVL epoch at 19.0475 s left out, beyond the IMU or GT span by less than one "
        "of its samples"
    ]
    mutate_delete_lines(folder, IMU1, len(lines(folder / IMU1)) - 1, len(lines(folder / IMU1)))  # 30 ms: refused
    with pytest.raises(RawLogError, match=r"line 21: DVL time 19.0475 s is outside the IMU span"):
        read_mission(folder, INGEST)


def test_blank_lines_at_a_files_end_are_not_rows(tmp_path):
    folder = write_mission(tmp_path)
    (folder / IMU1).write_text((folder / IMU1).read_text() + "\n\n  \n")
    (folder / DVL1).write_bytes((folder / DVL1).read_bytes().replace(b"\n", b"\r\n") + b"\r\n")
    want = read_mission(write_mission(tmp_path / "plain"), INGEST)
    pd.testing.assert_frame_equal(read_mission(folder, INGEST), want)
    mutate_insert_line(folder, DVL1, 6, "")  # one before data is still refused
    with pytest.raises(RawLogError, match="line 6: empty line"):
        read_mission(folder, INGEST)


# ---------------------------------------------------------------- the real logs


def read_raw(path):
    """Return a raw CSV as float rows, parsed independently of pandas."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return np.array(rows[1:], dtype=float)


@pytest.fixture(scope="module")
def real_out(tmp_path_factory):
    if not REAL.is_dir():
        pytest.skip(f"real Snapir logs not found at {REAL}")
    before = file_state(REAL)
    out = tmp_path_factory.mktemp("real") / "canonical"
    invalid = ingest(REAL, out, IngestConfig())
    return invalid, out, before


def test_real_logs_ingest_to_399_rows(real_out):
    invalid, out, before = real_out
    assert list(invalid) == [f"Trajectory{k}" for k in range(1, 10)]
    assert all(n == 0 for counts in invalid.values() for n in counts.values())  # no false alarm
    for name in invalid:
        table = pd.read_parquet(out / f"{name}.parquet")
        assert table.shape == (399, 16 + 600) and table["dvl_valid"].all()
        assert table["epoch"].tolist() == list(range(1, 400))
    assert file_state(REAL) == before  # bytes and mtimes unchanged


@pytest.mark.parametrize("k", [1, 9])
def test_real_window_holds_the_imu_between_dvl_epochs(real_out, k):
    _, out, _ = real_out
    table = pd.read_parquet(out / f"Trajectory{k}.parquet")
    imu = read_raw(REAL / f"Trajectory{k}" / f"IMU_trajectory{k}.csv")
    t_dvl = read_raw(REAL / f"Trajectory{k}" / f"DVL_trajectory{k}.csv")[:, 0]
    windows = imu_window_array(table, 100)
    t_imu = imu[:, 0].tolist()
    for epoch in (1, 200, 399):
        t0, t1 = t_dvl[epoch - 1], t_dvl[epoch]
        for j in range(100):
            tau = t0 + (j + 1) * (t1 - t0) / 100
            i = min(bisect.bisect_right(t_imu, tau), len(t_imu) - 1)  # raw rows i-1, i bracket tau
            w = (tau - t_imu[i - 1]) / (t_imu[i] - t_imu[i - 1])
            want = (1 - w) * imu[i - 1, 1:] + w * imu[i, 1:]
            np.testing.assert_allclose(windows[epoch - 1, j], want, rtol=0, atol=1e-9)
    # Row-index alignment would take raw rows 39800..39899 for epoch 399; by then the clocks
    # have drifted about 1 s apart, so the window must not match that block.
    assert np.abs(windows[398] - imu[39800:39900, 1:]).max() > 1e-2


def test_config_refuses_impossible_values():
    with pytest.raises(ConfigError, match="min_epochs >= 2"):
        IngestConfig(min_epochs=1)
