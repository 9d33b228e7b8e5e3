"""Faults injected into a copy of a real trajectory: invalid DVL epochs masked (or refused), faulty IMU refused.

Each test copies ../shared/data/snapir-akit/Trajectory3 into tmp_path, injects one fault as a real
sensor shows it, and checks the message or the masked epochs; the real files must stay untouched.
"""

import hashlib
import math
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from stbeamsnet.data.dataset import DatasetConfig, OutageConfig, make_dataset, outage_mask
from stbeamsnet.data.ingest import IngestConfig, ingest, read_mission
from stbeamsnet.data.samples import load
from stbeamsnet.data.validity import jumps, usable_rows
from stbeamsnet.errors import RawLogError

ROOT = Path(__file__).resolve().parents[2]
REAL = ROOT.parent / "shared" / "data" / "snapir-akit"
K = 3
DVL, IMU = f"DVL_trajectory{K}.csv", f"IMU_trajectory{K}.csv"
REFUSE = IngestConfig(invalid_dvl="refuse")

pytestmark = pytest.mark.skipif(not REAL.is_dir(), reason=f"real Snapir logs not found at {REAL}")


def state(folder: Path) -> dict:
    return {p.name: (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns) for p in folder.glob("*.csv")}


@pytest.fixture(scope="module")
def source_state():
    return state(REAL / f"Trajectory{K}")


@pytest.fixture
def mission(tmp_path, source_state):
    """Return a fresh copy of the real trajectory; afterwards the real files must be as they were."""
    folder = tmp_path / "raw" / f"Trajectory{K}"
    shutil.copytree(REAL / f"Trajectory{K}", folder)
    yield folder
    assert state(REAL / f"Trajectory{K}") == source_state


def edit(path: Path, rows, columns, value) -> None:
    """Set the cells of data rows `rows` (0-based, line = row + 2) and `columns` to `value` (a string or a function)."""
    lines = path.read_text().splitlines()
    for r in rows:
        fields = lines[r + 1].split(",")
        for c in columns:
            fields[c] = value(fields[c]) if callable(value) else value
        lines[r + 1] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


def freeze(path: Path, rows, source: int) -> None:
    """Give data rows `rows` the velocity cells of row `source`, as a DVL whose output stopped updating."""
    lines = path.read_text().splitlines()
    cells = lines[source + 1].split(",")[1:4]
    for r in rows:
        lines[r + 1] = ",".join(lines[r + 1].split(",")[:1] + cells)
    path.write_text("\n".join(lines) + "\n")


def edit_frame(path: Path, change) -> None:
    df = pd.read_csv(path)
    change(df)
    df.to_csv(path, index=False)


def shift(dx: float):
    return lambda cell: repr(float(cell) + dx)


# ---------------------------------------------------------------- DVL: masked as outages, or refused

XYZ = (1, 2, 3)
# (id, mutation of the DVL file, rows it makes invalid, their fault, refusal message after "<path>: ")
DVL_FAULTS = [
    (
        "empty and NaN cells",
        lambda p: (edit(p, range(100, 105), XYZ, ""), edit(p, range(105, 110), XYZ, "nan")),
        range(100, 110),
        "nan",
        "lines 102-111: 10 DVL epochs with empty, NaN or infinite velocity cells; 10 invalid DVL epochs in all "
        "(nan 10); refused as ingest.invalid_dvl=refuse (mask treats them as outages)",
    ),
    (
        "sentinel",
        lambda p: edit(p, range(100, 120), XYZ, "-32.768"),
        range(100, 120),
        "sentinel",
        "lines 102-121: 20 DVL epochs with -32.768, the invalid-measurement sentinel of DVL outputs "
        "(RDI PD0: -32768 mm/s), not a velocity nor a unit problem: the DVL lost bottom lock; "
        "20 invalid DVL epochs in all (sentinel 20); refused as ingest.invalid_dvl=refuse "
        "(mask treats them as outages)",
    ),
    (
        "raw PD0 sentinel in one component",
        lambda p: edit(p, range(300, 305), (3,), "-32768"),
        range(300, 305),
        "sentinel",
        "lines 302-306: 5 DVL epochs with -32768, the invalid-measurement sentinel",
    ),
    (
        "zeros while moving",
        lambda p: edit(p, range(200, 230), XYZ, "0.0"),
        range(200, 230),
        "zero",
        "lines 202-231: 30 DVL epochs with a zero vector while the GT speed is 1.4 m/s or more "
        "(dvl_zero_mps=0.01, moving_speed_mps=0.3); 30 invalid DVL epochs in all (zero 30)",
    ),
    (
        "stale output",
        lambda p: freeze(p, range(150, 170), 149),
        range(150, 170),
        "stale",
        "lines 152-171: 20 DVL epochs with the vector (1.81, -0.0919, -0.0212) m/s of line 151 repeated exactly for "
        "20.1 s, max_stale_s=3.0: a stale DVL output; 20 invalid DVL epochs in all (stale 20)",
    ),
    (
        "one-epoch jump",
        lambda p: edit(p, [150], (1,), shift(3.0)),
        [150],
        "jump",
        "line 152: 1 DVL epoch with a jump to (4.8, -0.0957, -0.012) from (1.81, -0.0919, -0.0212) m/s, "
        "more than dvl_max_jump_mps=1.5 per epoch, which no vehicle does; 1 invalid DVL epoch in all (jump 1)",
    ),
    (
        "jump at the first epoch",
        lambda p: edit(p, [0, 1], (1,), shift(3.0)),
        [0, 1],
        "jump",
        "lines 2-3: 2 DVL epochs with a jump to",
    ),
]


@pytest.mark.parametrize("mutate, rows, fault, message", [f[1:] for f in DVL_FAULTS], ids=[f[0] for f in DVL_FAULTS])
def test_invalid_dvl_epochs_are_masked_or_refused(mission, mutate, rows, fault, message):
    mutate(mission / DVL)
    table = read_mission(mission, IngestConfig())
    epochs = [r for r in rows if r >= 1]  # DVL row k is epoch k; epoch 0 has no row in the table
    invalid = table["epoch"][~table["dvl_valid"]].tolist()
    assert invalid == epochs
    assert set(table["dvl_fault"][~table["dvl_valid"]]) == ({fault} if epochs else set())
    assert table.loc[~table["dvl_valid"], ["dvl_x", "dvl_y", "dvl_z"]].isna().all().all()
    assert (table["dvl_fault"][table["dvl_valid"]] == "").all()
    with pytest.raises(RawLogError) as err:
        read_mission(mission, REFUSE)
    assert str(err.value).startswith(f"{mission / DVL}: {message}")
    assert "cm/s" not in str(err.value) and "\n" not in str(err.value)


BENIGN_DVL = [
    ("a 1 m/s change in one epoch", lambda p: edit(p, [150], (1,), shift(1.0))),
    ("one zero component", lambda p: edit(p, range(200, 230), (3,), "0.0")),
    ("mm resolution", lambda p: edit(p, range(0, 400), XYZ, lambda c: f"{float(c):.3f}")),
    (
        "a vector repeated for 2 s",
        lambda p: freeze(p, [150, 151], 149),
    ),
]


@pytest.mark.parametrize("mutate", [b[1] for b in BENIGN_DVL], ids=[b[0] for b in BENIGN_DVL])
def test_benign_dvl_variants_are_accepted_as_before(mission, mutate):
    mutate(mission / DVL)
    for cfg in (IngestConfig(), REFUSE):
        table = read_mission(mission, cfg)
        assert table["dvl_valid"].all() and len(table) == 399


def test_an_unknown_invalid_value_is_not_blamed_on_units(mission):
    edit(mission / DVL, range(50, 52), XYZ, "-99.999")
    with pytest.raises(RawLogError) as err:
        read_mission(mission, IngestConfig())
    assert str(err.value) == (
        f"{mission / DVL}: line 52: speed 173.2 exceeds speed_max_mps=10.0, which no AUV reaches; the file's "
        "median speed is 1.61 m/s, so not a unit problem: an invalid-measurement value? ingest.dvl_sentinels_mps "
        "lists those masked as outages"
    )
    table = read_mission(mission, replace(IngestConfig(), dvl_sentinels_mps=(-32.768, -99.999)))
    assert (~table["dvl_valid"]).sum() == 2


def test_a_mission_left_with_too_few_valid_epochs_is_refused(mission):
    edit(mission / DVL, range(5, 400), XYZ, "")
    with pytest.raises(RawLogError) as err:
        read_mission(mission, IngestConfig())
    assert str(err.value) == (
        f"{mission / DVL}: only 4 of 399 DVL epochs are valid (nan 395), a mission needs at least min_epochs=10"
    )


def test_jump_reference_is_anchored_after_an_outage():
    t = np.arange(12.0)
    v = np.column_stack([np.r_[np.full(6, 1.0), np.full(6, 2.2)], np.zeros(12), np.zeros(12)])
    ok = np.ones(12, dtype=bool)
    v[6] += 3.0  # a spike
    assert np.flatnonzero(jumps(t, v, ok, 1.5)).tolist() == [6]
    ok[4:6] = False  # an outage before the spike: the new level after it is anchored, the spike still flagged
    assert np.flatnonzero(jumps(t, v, ok, 1.5)).tolist() == [6]


# ---------------------------------------------------------------- IMU: refused with file, channel and lines


def hold(df, rows, cols):
    df.iloc[rows, list(cols)] = df.iloc[rows.start, list(cols)].to_numpy()


IMU_FAULTS = [
    (
        "one frozen channel",
        lambda df: hold(df, range(10000, 10500), [4]),
        "lines 10002-10501: GYRO X [rad/s] stays exactly 0.0004 for 4.99 s, longer than max_frozen_s=2.0: "
        "a frozen channel",
    ),
    (
        "every channel frozen",
        lambda df: hold(df, range(10000, 11000), range(1, 7)),
        "lines 10002-11001: ACC X [m/s^2] stays exactly -0.0216 for 9.99 s, longer than max_frozen_s=2.0: "
        "a frozen channel",
    ),
    (
        "saturated accelerometer",
        lambda df: df.__setitem__(df.columns[1], df.iloc[:, 1].clip(upper=df.iloc[:, 1].quantile(0.995))),
        "lines 18212-21040: ACC X [m/s^2] sits at exactly its largest value 0.4077 in 201 samples (2.01 s in all), "
        "more than max_saturated_s=0.2: stuck at its saturation value",
    ),
    (
        "accelerometer axis in g for 10 s",
        lambda df: df.__setitem__(
            df.columns[3], np.where(df.index.isin(range(20000, 21000)), df.iloc[:, 3] / 9.80665, df.iloc[:, 3])
        ),
        "lines 19952-21054: mean |ACC| over t = 199.499 .. 210.526 s is 1.001 .. 5.758 m/s^2, outside "
        "acc_norm_interval_range_mps2=[8.0, 11.6] around gravity; "
        "ACC Z [m/s^2] moved most (-9.79 elsewhere, -1.82 here)",
    ),
    (
        "pitch gyro in deg/s",
        lambda df: df.__setitem__(df.columns[5], df.iloc[:, 5] * 180 / math.pi),
        "lines 12032-18046: RMS of GYRO Y [rad/s] over t = 120.301 .. 180.451 s is 105 times the RMS GT pitch rate "
        "(allowed 0.1 .. 10.0); is the channel in deg/s?",
    ),
    (
        "roll gyro in deg/s",
        lambda df: df.__setitem__(df.columns[4], df.iloc[:, 4] * 180 / math.pi),
        "line 16672: |GYRO X [rad/s]| = 5.237 exceeds gyro_max_radps=5.0; is the gyro in deg/s?",
    ),
]


@pytest.mark.parametrize("change, message", [f[1:] for f in IMU_FAULTS], ids=[f[0] for f in IMU_FAULTS])
def test_faulty_imu_is_refused_naming_file_channel_and_lines(mission, change, message):
    edit_frame(mission / IMU, change)
    for cfg in (IngestConfig(), REFUSE):
        with pytest.raises(RawLogError) as err:
            read_mission(mission, cfg)
        assert str(err.value) == f"{mission / IMU}: {message}"


BENIGN_IMU = [
    ("every channel still for 1 s", lambda df: hold(df, range(10000, 10100), range(1, 7))),
    (
        "a peak held for 8 samples",
        lambda df: df.__setitem__(df.columns[1], df.iloc[:, 1].clip(upper=df.iloc[:, 1].nlargest(8).iloc[-1])),
    ),
    ("gyro scale off by 50 %", lambda df: df.__setitem__(df.columns[6], df.iloc[:, 6] * 1.5)),
]


@pytest.mark.parametrize("change", [b[1] for b in BENIGN_IMU], ids=[b[0] for b in BENIGN_IMU])
def test_benign_imu_variants_are_accepted_as_before(mission, change):
    edit_frame(mission / IMU, change)
    assert len(read_mission(mission, IngestConfig())) == 399


# ---------------------------------------------------------------- the dataset stage: real outages


def test_masked_epochs_are_never_a_target_a_past_vector_or_scored(mission, tmp_path):
    edit(mission / DVL, range(100, 120), XYZ, "-32.768")  # 20 s of bottom lock lost
    counts = ingest(mission.parent, tmp_path / "ingested", IngestConfig())
    assert counts == {f"Trajectory{K}": {"nan": 0, "sentinel": 20, "zero": 0, "stale": 0, "jump": 0, "bias": 0}}
    dataset, outage = DatasetConfig(), OutageConfig()
    summary = make_dataset(tmp_path / "ingested", tmp_path / "dataset", dataset, outage, seed=42, window=100)
    samples = load(tmp_path / "dataset" / "samples.npz")
    bad = set(range(100, 120))
    epoch = samples["epoch"]
    assert not bad & set(epoch.tolist())  # never a target
    for k in epoch:  # never a measured past vector
        assert not bad & set(range(k - dataset.n_past, k))
    assert np.isfinite(samples["dvl_past"]).all() and np.isfinite(samples["target"]).all()
    # Every other window is kept: 399 epochs, 3 without a full past, 20 invalid, 3 whose past holds one.
    assert len(epoch) == 399 - 3 - 20 - 3
    scheduled = set(np.arange(4, 400)[outage_mask(np.arange(4, 400), outage)].tolist())
    scored = set(epoch[samples["is_outage"]].tolist())
    assert scored == scheduled - bad - {120}  # epoch 120's past holds 117 .. 119
    (m,) = summary["missions"]
    assert m["invalid_epochs"] == 20 and m["invalid_by_check"]["sentinel"] == 20
    assert m["dropped_samples"] == 23 and m["dropped_outage_epochs"] == len(scheduled) - len(scored) == 6
    assert summary["n_invalid"] == 20


def test_epochs_of_a_long_outage_need_its_whole_history():
    valid = np.ones(20, dtype=bool)
    valid[7] = False
    step = np.where(np.arange(20) % 6 >= 6 - 3, np.arange(20) % 6 - 3, 0)  # outages of 3 at rows 3..5, 9..11, ...
    keep = usable_rows(valid, 2 + step)
    assert keep.tolist()[:3] == [False, False, True]
    assert not keep[7:12].any()  # 10 and 11 are steps 1 and 2 of the outage starting at 9: they need row 7
    assert keep[12] and keep[3:7].all()


# ---------------------------------------------------------------- the stage: exit status, one line, counts


def stage(*overrides: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    return subprocess.run(
        [sys.executable, "-m", "pipeline.ingest", *overrides], cwd=ROOT, env=env, capture_output=True, text=True
    )


def test_ingest_stage_counts_masked_epochs_or_refuses_with_one_line(mission, tmp_path):
    edit(mission / DVL, range(100, 120), XYZ, "-32.768")
    common = [f"data.raw_dir={mission.parent}", f"hydra.run.dir={tmp_path / 'hydra'}"]
    done = stage(*common, f"paths.ingested={tmp_path / 'masked'}")
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"ingest: invalid DVL epochs per mission, masked as outages: Trajectory{K} 20 (sentinel 20)" in done.stdout
    done = stage(*common, f"paths.ingested={tmp_path / 'refused'}", "ingest.invalid_dvl=refuse")
    assert done.returncode == 2 and not (tmp_path / "refused").exists()
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith(
        f"error: {mission / DVL}: lines 102-121: 20 DVL epochs with -32.768, the invalid-measurement"
    )
