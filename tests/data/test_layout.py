"""Tests of declared layouts and IMU rates (stbeamsnet.data.layout, stbeamsnet.data.resample) on a real mission."""

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from stbeamsnet.config import compose, to_dataclass
from stbeamsnet.data.beams import beam_velocities
from stbeamsnet.data.ingest import IngestConfig, ignored, ingest, read_mission
from stbeamsnet.data.layout import G_MPS2, DvlLayout, GtLayout, ImuLayout, Layout
from stbeamsnet.data.rawfiles import SNAPIR
from stbeamsnet.errors import ConfigError, RawLogError

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "snapir-akit"
SPAN_S = 60.0  # the first minute of a real mission: every check runs, in a fraction of a second

CONF_LAYOUTS = sorted(p.stem for p in (Path(__file__).resolve().parents[2] / "conf" / "layout").glob("*.yaml"))


def conf_layout(name: str) -> Layout:
    """Return conf/layout/<name>.yaml as the ingest stage reads it."""
    return to_dataclass(Layout, compose([f"layout={name}"])["layout"], "layout")


MYAUV = conf_layout("myauv")  # the README's worked example: renamed columns, ms, g, deg/s, mm/s, cm/s, deg


def first_minute(root: Path, k: int = 1) -> Path:
    """Return a copy of the first SPAN_S seconds of real mission k, in the Snapir layout, under root."""
    folder = root / f"Trajectory{k}"
    folder.mkdir(parents=True)
    for kind in ("IMU", "DVL", "GT"):
        df = pd.read_csv(REAL / f"Trajectory{k}" / f"{kind}_trajectory{k}.csv")
        df[df["Time [s]"] <= SPAN_S].to_csv(folder / f"{kind}_trajectory{k}.csv", index=False, float_format="%.17g")
    return folder


def frames(folder: Path, k: int = 1) -> dict[str, pd.DataFrame]:
    return {kind: pd.read_csv(folder / f"{kind}_trajectory{k}.csv") for kind in ("IMU", "DVL", "GT")}


def assert_tables_close(a: pd.DataFrame, b: pd.DataFrame):
    """The same table up to the round-off of unit factors: every column, every row, relative 1e-12."""
    assert list(a.columns) == list(b.columns) and len(a) == len(b)
    pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-12, atol=1e-12)


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    folder = first_minute(tmp_path_factory.mktemp("plain"))
    return folder, read_mission(folder, IngestConfig())


@pytest.mark.parametrize("name", CONF_LAYOUTS)
def test_every_layout_of_conf_is_one_ingest_can_read(name):
    layout = conf_layout(name)
    assert layout.name == name and layout.format in ("csv", "rosbag")
    assert len(layout.columns("IMU")) == 7 and len(layout.columns("GT")) == 10


def test_the_snapir_layout_of_conf_is_the_default_and_reads_the_real_logs_as_before(plain):
    assert to_dataclass(Layout, compose()["layout"], "layout") == SNAPIR
    assert MYAUV.imu.acc_unit == "g" and MYAUV.time_unit == "ms" and MYAUV.dvl.unit == "mm/s"
    folder, table = plain
    assert len(table) == 59 and table["dvl_valid"].all()  # epochs 1 .. 59: t <= 59.15 s
    raw = frames(folder)["DVL"]
    np.testing.assert_array_equal(table["dvl_x"], raw["DVL X [m/s]"].to_numpy()[1:])  # bit for bit


def test_a_mission_renamed_and_rescaled_through_another_layout_ingests_to_the_same_table(plain, tmp_path):
    folder, want = plain
    raw = frames(folder)
    mission = tmp_path / "dive_1"
    mission.mkdir()
    imu, dvl, gt = raw["IMU"].to_numpy(), raw["DVL"].to_numpy(), raw["GT"].to_numpy()
    deg = 180 / math.pi
    extra = {"temp": np.full(len(dvl), 11.5)}  # a column the layout does not name
    written = {
        "imu_1.csv": (("stamp", "fx", "fy", "fz", "wx", "wy", "wz"), [1e3, *[1 / G_MPS2] * 3, *[deg] * 3], imu, {}),
        "dvl_1.csv": (("stamp", "u", "v", "w"), [1e3, 1e3, 1e3, 1e3], dvl, extra),
        "ins_1.csv": (
            ("stamp", "lon", "lat", "alt", "vn", "ve", "vd", "roll", "pitch", "yaw"),
            [1e3, deg, deg, 1, 100, 100, 100, deg, deg, deg],
            gt,
            {},
        ),
    }
    for name, (columns, factors, values, more) in written.items():
        df = pd.DataFrame(values * np.asarray(factors), columns=columns).assign(**more)
        df[list(reversed(df.columns))].to_csv(mission / name, index=False, float_format="%.17g")  # another order
    got = read_mission(mission, IngestConfig(), layout=MYAUV)
    assert_tables_close(got, want)
    assert ignored(tmp_path, MYAUV) == "dive_1 DVL: temp"
    out = tmp_path / "out"
    assert list(ingest(tmp_path, out, IngestConfig(), layout=MYAUV)) == ["dive_1"]
    assert (out / "dive_1.parquet").is_file()


def test_an_undeclared_unit_is_caught_by_the_unit_checks(plain, tmp_path):
    folder, _ = plain
    shutil.copytree(folder, tmp_path / "Trajectory1")
    g_layout = dataclasses.replace(SNAPIR, imu=dataclasses.replace(SNAPIR.imu, acc_unit="g"))
    with pytest.raises(RawLogError, match=r"IMU_trajectory1\.csv: mean \|ACC\| is 96\.\d+, expected about 9\.8"):
        read_mission(tmp_path / "Trajectory1", IngestConfig(), layout=g_layout)


def test_beam_velocities_give_the_vector_and_an_invalid_beam_masks_its_epoch(plain, tmp_path):
    folder, want = plain
    mission = tmp_path / "Trajectory1"
    shutil.copytree(folder, mission)
    dvl = frames(folder)["DVL"]
    beams = beam_velocities(dvl.iloc[:, 1:4].to_numpy(), 20.0)
    names = ["B1 [m/s]", "B2 [m/s]", "B3 [m/s]", "B4 [m/s]"]
    df = pd.DataFrame(beams, columns=names).assign(**{"Time [s]": dvl["Time [s]"]})
    df.loc[30, "B3 [m/s]"] = -32.768  # the sentinel of one beam: bottom lock lost on it
    df.loc[40, "B2 [m/s]"] = np.nan
    df.to_csv(mission / "DVL_trajectory1.csv", index=False, float_format="%.17g")
    layout = dataclasses.replace(SNAPIR, dvl=dataclasses.replace(SNAPIR.dvl, beams=tuple(names)))
    got = read_mission(mission, IngestConfig(), layout=layout)
    bad = got["epoch"].isin([30, 40]).to_numpy()  # line 32 is epoch 30 (epoch 0 is the first row)
    assert list(got.loc[bad, "dvl_fault"]) == ["nan", "nan"] and not got.loc[~bad, "dvl_valid"].eq(False).any()
    v = got.loc[~bad, ["dvl_x", "dvl_y", "dvl_z"]].to_numpy()
    np.testing.assert_allclose(v, want.loc[~bad, ["dvl_x", "dvl_y", "dvl_z"]].to_numpy(), rtol=0, atol=1e-12)


def test_a_declared_dvl_rotation_turns_the_imu_into_the_dvls_axes(plain, tmp_path):
    folder, want = plain
    mission = tmp_path / "Trajectory1"
    shutil.copytree(folder, mission)
    imu = frames(folder)["IMU"]
    c, s = math.cos(0.7), math.sin(0.7)
    r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # an IMU mounted turned 40 deg about z
    turned = imu.copy()
    turned.iloc[:, 1:4] = imu.iloc[:, 1:4].to_numpy() @ r.T
    turned.iloc[:, 4:7] = imu.iloc[:, 4:7].to_numpy() @ r.T
    turned.to_csv(mission / "IMU_trajectory1.csv", index=False, float_format="%.17g")
    layout = dataclasses.replace(SNAPIR, dvl=dataclasses.replace(SNAPIR.dvl, rotation=tuple(map(tuple, r))))
    assert_tables_close(read_mission(mission, IngestConfig(), layout=layout), want)
    assert not np.allclose(read_mission(mission, IngestConfig())["acc_x_50"], want["acc_x_50"], atol=0.05)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"time_unit": "min"}, r"layout \(snapir\)\.time_unit: unknown unit 'min' \(known: s, ms, us, ns\)"),
        ({"format": "hdf5"}, r"layout \(snapir\)\.format must be csv or rosbag, got 'hdf5'"),
        ({"mission": "dive"}, r"layout \(snapir\)\.mission must hold \{k\} once"),
        ({"dvl": DvlLayout(beams=("a", "b", "c"))}, r"dvl\.beams must name the 4 beam columns or none, got 3"),
        ({"dvl": DvlLayout(rotation=((1, 0, 0), (0, 1, 0), (0, 0, -1)))}, r"dvl\.rotation must be a 3 x 3 rotation"),
        ({"imu": ImuLayout(gyro_unit="rpm")}, r"imu\.gyro_unit: unknown unit 'rpm' \(known: rad/s, deg/s\)"),
        (
            {"gt": GtLayout(velocity=("vn", "ve"))},
            r"gt\.velocity must name 3 columns \(x, y, z, in that order\), got 2",
        ),
    ],
)
def test_a_layout_no_reader_can_use_is_refused_naming_its_key(change, message):
    with pytest.raises(ConfigError, match=message):
        dataclasses.replace(SNAPIR, **change)


def test_missions_are_found_by_the_layouts_pattern(tmp_path):
    for name in ("dive_2", "dive_10", "dive_x", "notes"):
        (tmp_path / name).mkdir()
    with pytest.raises(RawLogError, match=r"imu_2\.csv: file missing"):
        ingest(tmp_path, tmp_path.parent / "out", IngestConfig(), layout=MYAUV)
    with pytest.raises(RawLogError, match=r"no mission folders named Trajectory\{k\}"):
        ingest(tmp_path, tmp_path.parent / "out", IngestConfig())
