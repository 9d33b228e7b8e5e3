"""Tests of reading a mission from ROS1 and ROS2 bags (stbeamsnet.data.rosbag): bags written with rosbags'
own writers from a real Snapir mission's first minute read back to the CSV path's arrays."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bags import mission_arrays, mission_streams, write_bag, write_topics
from stbeamsnet.config import compose, to_dataclass
from stbeamsnet.data.ingest import IngestConfig, ingest
from stbeamsnet.data.layout import Layout
from stbeamsnet.data.rawfiles import DVL_COLUMNS, GT_COLUMNS, IMU_COLUMNS, SNAPIR
from stbeamsnet.data.rosbag import BagTopics, read_bag
from stbeamsnet.errors import ConfigError, RawLogError

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "snapir-akit"
pytestmark = pytest.mark.skipif(
    not REAL.is_dir(), reason="the real Snapir logs (../shared/data/snapir-akit) are not here"
)
KINDS = [(2, "sqlite3"), (2, "mcap"), (1, None)]  # rosbags 0.11.9 writes ROS2 mcap as well as sqlite3
IDS = ["ros2-sqlite3", "ros2-mcap", "ros1"]
EPOCH_NS = 1_654_646_400 * 10**9  # 2022-06-08, the Snapir mission's day, as absolute stamps


@pytest.fixture(scope="module")
def minute():
    """(imu, dvl, gt) of Trajectory1's first 60 s as the CSV path reads them."""
    return mission_arrays(REAL / "Trajectory1", 60.0)


@pytest.fixture(scope="module")
def seconds(minute):
    """The first 8 s: enough for the option and error tests."""
    return tuple(a[a[:, 0] <= 8.0] for a in minute)


def bag_path(tmp_path, version, name="mission"):
    return tmp_path / (f"{name}.bag" if version == 1 else name)


def assert_same(got, want, t_shift_s=0.0):
    """The bag's arrays equal the CSV path's: times to 1e-9 s, values to 1e-12, attitude (via quaternion) to 1e-9."""
    for g, w in zip(got, want):
        assert g.dtype == np.float64 and g.shape == w.shape
        np.testing.assert_allclose(g[:, 0], w[:, 0] + t_shift_s, rtol=0, atol=1e-9)
    for g, w in zip(got[:2], want[:2]):
        np.testing.assert_allclose(g[:, 1:], w[:, 1:], rtol=1e-12, atol=0)
    np.testing.assert_allclose(got[2][:, 1:7], want[2][:, 1:7], rtol=1e-12, atol=0)
    np.testing.assert_allclose(got[2][:, 7:], want[2][:, 7:], rtol=0, atol=1e-9)


@pytest.mark.parametrize("version, storage", KINDS, ids=IDS)
def test_bag_reads_back_the_csv_arrays(tmp_path, minute, version, storage):
    path = write_bag(minute, bag_path(tmp_path, version), version=version, storage=storage)
    if storage == "mcap":
        assert list(path.glob("*.mcap"))
    imu, dvl, gt = read_bag(path)
    assert_same((imu, dvl, gt), minute)
    assert (len(imu), len(dvl), len(gt)) == (6000, 60, 60)
    assert gt[:, 9].min() >= 0 and gt[:, 9].max() < 2 * math.pi  # the file's yaw range, [0, 2 pi)
    assert gt[:, 9].max() > math.pi  # so the test covers yaw beyond atan2's range


def test_a_plain_mapping_of_topics_reads_like_the_dataclass(tmp_path, seconds):
    topics = {"imu": "/phins/imu", "dvl": "/rdi/twist", "gt": "/delph/odometry"}
    path = write_bag(seconds, tmp_path / "bag", BagTopics(**topics))
    assert_same(read_bag(path, topics), seconds)


@pytest.mark.parametrize("version", [2, 1])
def test_absolute_stamps_keep_nanoseconds_and_receive_time_is_read_on_request(tmp_path, seconds, version):
    path = write_bag(seconds, bag_path(tmp_path, version), version=version, offset_ns=EPOCH_NS, latency_ns=2_500_000)
    # The origin subtracted in integer ns, so absolute stamps still round-trip to 1e-9 s.
    assert_same(read_bag(path, BagTopics(t0_ns=None)), seconds)
    assert_same(read_bag(path, BagTopics(t0_ns=EPOCH_NS, receive_time=True)), seconds, t_shift_s=0.0025)


def test_yaw_range_follows_yaw_min_and_twist_with_covariance_is_a_dvl(tmp_path, minute):
    path = write_bag(minute, tmp_path / "bag", dvl_covariance=True)
    imu, dvl, gt = read_bag(path, BagTopics(yaw_min_rad=-math.pi))
    want = minute[2][:, 9]
    np.testing.assert_allclose(gt[:, 9], np.where(want >= math.pi, want - 2 * math.pi, want), rtol=0, atol=1e-9)
    assert gt[:, 9].min() < 0
    np.testing.assert_allclose(dvl[:, 1:], minute[1][:, 1:], rtol=1e-12, atol=0)


def test_an_invalid_dvl_epoch_passes_through_as_nan(tmp_path, seconds):
    imu, dvl, gt = (a.copy() for a in seconds)
    dvl[1, 1:] = np.nan
    _, got, _ = read_bag(write_bag((imu, dvl, gt), tmp_path / "bag"))
    assert np.isnan(got[1, 1:]).all() and np.isfinite(np.delete(got, 1, axis=0)).all()


def one_line(err, path):
    text = str(err.value)
    assert "\n" not in text and text.startswith(f"{path}: ")
    return text


def test_missing_path_and_files_that_are_no_bag(tmp_path):
    csv = REAL / "Trajectory1" / "DVL_trajectory1.csv"
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag\n")
    (tmp_path / "folder").mkdir()
    for path in (csv, junk, tmp_path / "folder"):
        with pytest.raises(RawLogError) as err:
            read_bag(path)
        assert "not a readable ROS1 (.bag) or ROS2 bag (folder with metadata.yaml)" in one_line(err, path)
    with pytest.raises(RawLogError) as err:
        read_bag(tmp_path / "absent")
    assert one_line(err, tmp_path / "absent").endswith(": bag does not exist")


@pytest.mark.parametrize("version", [2, 1])
def test_a_missing_topic_names_the_topics_the_bag_holds(tmp_path, seconds, version):
    path = write_bag(seconds, bag_path(tmp_path, version), version=version)
    with pytest.raises(RawLogError) as err:
        read_bag(path, BagTopics(gt="/nav/odom"))
    assert one_line(err, path).endswith(
        ": no topic /nav/odom (gt) in the bag; it holds /dvl/twist, /gt/odometry, /imu/data"
    )


@pytest.mark.parametrize("version", [2, 1])
def test_a_wrong_message_type_and_an_empty_topic(tmp_path, seconds, version):
    streams = mission_streams(seconds, version=version)
    wrong = {**streams, "/dvl/twist": streams["/imu/data"]}
    path = write_topics(bag_path(tmp_path, version, "wrong"), wrong, version)
    with pytest.raises(RawLogError) as err:
        read_bag(path)
    assert one_line(err, path).endswith(
        ": topic /dvl/twist (dvl) holds sensor_msgs/msg/Imu messages, expected geometry_msgs/msg/TwistStamped or "
        "geometry_msgs/msg/TwistWithCovarianceStamped"
    )
    empty = {**streams, "/gt/odometry": ("nav_msgs/msg/Odometry", [])}
    path = write_topics(bag_path(tmp_path, version, "empty"), empty, version)
    with pytest.raises(RawLogError) as err:
        read_bag(path)
    assert one_line(err, path).endswith(": topic /gt/odometry (gt) holds no messages")


def test_stamps_that_go_back_and_a_non_finite_imu_value_are_refused(tmp_path, seconds):
    streams = mission_streams(seconds)
    _, gt = streams["/gt/odometry"]
    gt[4][1].header.stamp, gt[5][1].header.stamp = gt[5][1].header.stamp, gt[4][1].header.stamp  # recorded in order
    path = write_topics(tmp_path / "back", streams)
    with pytest.raises(RawLogError) as err:
        read_bag(path)
    assert one_line(err, path).endswith(
        ": topic /gt/odometry: message 6's time 4.010025063 s is before the previous one's 5.012531328 s; "
        "timestamps must increase"
    )
    imu, dvl, gt = (a.copy() for a in seconds)
    imu[7, 5] = np.inf
    path = write_bag((imu, dvl, gt), tmp_path / "inf")
    with pytest.raises(RawLogError) as err:
        read_bag(path)
    assert one_line(err, path).endswith(": topic /imu/data: message 8 at 0.07000175 s: non-finite GYRO Y [rad/s]")


def test_topic_settings_a_reader_cannot_follow_are_config_errors():
    with pytest.raises(ConfigError, match=r"position 'enu_m' is not supported; only 'lon_lat_alt_rad'.*ENU/NED"):
        BagTopics(position="enu_m")
    with pytest.raises(ConfigError, match="need topics of their own"):
        BagTopics(gt="/imu/data")
    with pytest.raises(ConfigError, match=r"unknown key\(s\) odom in the bag topics"):
        read_bag("anywhere", {"odom": "/odom"})


@pytest.mark.parametrize("version, storage", [(2, "sqlite3"), (1, None)], ids=["ros2", "ros1"])
def test_a_bag_layout_ingests_to_the_csv_paths_table(tmp_path, minute, version, storage):
    # Times on whole nanoseconds, as a bag's stamps are: both paths then read the same float64 times.
    minute = tuple(np.column_stack([np.round(a[:, 0] * 1e9) / 1e9, a[:, 1:]]) for a in minute)
    csv_raw = tmp_path / "csv"
    folder = csv_raw / "Trajectory1"
    folder.mkdir(parents=True)
    for kind, columns, rows in zip(("IMU", "DVL", "GT"), (IMU_COLUMNS, DVL_COLUMNS, GT_COLUMNS), minute):
        pd.DataFrame(rows, columns=columns).to_csv(
            folder / f"{kind}_trajectory1.csv", index=False, float_format="%.17g"
        )
    bags = tmp_path / "bags"
    bags.mkdir()
    write_bag(minute, bag_path(bags, version, "Trajectory1"), version=version, storage=storage)
    layout = to_dataclass(Layout, compose(["layout=snapir_ros"])["layout"], "layout")  # the Snapir's topics
    assert layout == dataclasses.replace(SNAPIR, name="snapir_ros", format="rosbag")
    out_csv, out_bag = tmp_path / "ingested-csv", tmp_path / "ingested-bag"
    ingest(csv_raw, out_csv, IngestConfig())
    assert list(ingest(bags, out_bag, IngestConfig(), layout=layout)) == ["Trajectory1"]  # ".bag" not in the name
    want, got = pd.read_parquet(out_csv / "Trajectory1.parquet"), pd.read_parquet(out_bag / "Trajectory1.parquet")
    attitude = ["gt_roll", "gt_pitch", "gt_yaw"]  # through a quaternion and back
    pd.testing.assert_frame_equal(got.drop(columns=attitude), want.drop(columns=attitude), check_exact=True)
    np.testing.assert_allclose(got[attitude], want[attitude], rtol=0, atol=1e-9)
