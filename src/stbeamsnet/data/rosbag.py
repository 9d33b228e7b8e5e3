"""One mission read from a ROS1 (.bag file) or ROS2 bag (folder with metadata.yaml, sqlite3 or mcap storage).

`read_bag` returns the arrays that `rawfiles.read_csv` gives a mission folder's three logs, columns as
IMU_COLUMNS, DVL_COLUMNS and GT_COLUMNS, float64, SI units:
- IMU, `sensor_msgs/msg/Imu`: linear_acceleration (specific force) and angular_velocity, as logged.
- DVL, `geometry_msgs/msg/TwistStamped` (twist.linear) or `.../TwistWithCovarianceStamped`
  (twist.twist.linear), in the DVL frame; NaN passes through as an invalid epoch.
- GT, `nav_msgs/msg/Odometry`. The only position convention so far is the Snapir GT's
  (`position: lon_lat_alt_rad`): pose.pose.position x, y, z go to the columns the CSV calls
  Longitude and Latitude [rad] and Altitude [m], in that order and as labelled. twist.twist.linear
  x, y, z is the velocity North, East, Down [m/s]. pose.pose.orientation is the attitude whose
  ZYX Euler angles are roll, pitch, yaw: R = Rz(yaw) Ry(pitch) Rx(roll) (Hamilton quaternion, body
  to NED, no ENU conversion); yaw is wrapped into [yaw_min_rad, yaw_min_rad + 2 pi), [0, 2 pi) as
  in the Snapir files.
Time is the header stamp (sec + nanosec) or, with `receive_time`, the bag's record time. Stamps stay
integer nanoseconds until `t0_ns` is subtracted, so seconds keep 1e-9 s resolution even when the
stamps are absolute (float64 seconds since 1970 resolve only ~2e-7 s). Messages are read by
rosbags' AnyReader and typestore; every problem a user can cause raises a one-line RawLogError.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys import Stores, get_typestore

from stbeamsnet.data.layout import BagTopics
from stbeamsnet.data.rawfiles import DVL_COLUMNS, GT_COLUMNS, IMU_COLUMNS
from stbeamsnet.errors import ConfigError, RawLogError


def _xyz(v) -> tuple[float, float, float]:
    return v.x, v.y, v.z


def _odometry_row(m) -> tuple[float, ...]:
    q = m.pose.pose.orientation
    return *_xyz(m.pose.pose.position), *_xyz(m.twist.twist.linear), q.w, q.x, q.y, q.z


# Per stream: {accepted message type: the row of values it gives}.
ROWS = {
    "imu": {"sensor_msgs/msg/Imu": lambda m: (*_xyz(m.linear_acceleration), *_xyz(m.angular_velocity))},
    "dvl": {
        "geometry_msgs/msg/TwistStamped": lambda m: _xyz(m.twist.linear),
        "geometry_msgs/msg/TwistWithCovarianceStamped": lambda m: _xyz(m.twist.twist.linear),
    },
    "gt": {"nav_msgs/msg/Odometry": _odometry_row},
}
COLUMNS = {"imu": IMU_COLUMNS, "dvl": DVL_COLUMNS, "gt": GT_COLUMNS}


def as_topics(topics: BagTopics | Mapping) -> BagTopics:
    """Return a BagTopics from itself or from a plain mapping of its fields (a layout's YAML)."""
    if isinstance(topics, BagTopics):
        return topics
    unknown = sorted(set(topics) - {f.name for f in dataclasses.fields(BagTopics)})
    if unknown:
        raise ConfigError(f"rosbag: unknown key(s) {', '.join(map(str, unknown))} in the bag topics")
    return BagTopics(**topics)


def read_bag(path: Path | str, topics: BagTopics | Mapping | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (imu, dvl, gt) float64 arrays (N, 7), (M, 4), (L, 10) of a bag, as read_csv gives the three logs;
    `topics` BagTopics()'s by default."""
    path, topics = Path(path), as_topics(BagTopics() if topics is None else topics)
    names = {"imu": topics.imu, "dvl": topics.dvl, "gt": topics.gt}
    if not path.exists():
        raise RawLogError(path, "bag does not exist")
    # Bags recorded without type definitions (ROS2 before Iron) are read with the standard types.
    try:
        with AnyReader([path], default_typestore=get_typestore(Stores.LATEST)) as reader:
            connections = [c for kind, topic in names.items() for c in _connections(path, reader, kind, topic)]
            kind_of = {topic: kind for kind, topic in names.items()}
            stamps = {kind: [] for kind in names}
            rows = {kind: [] for kind in names}
            for connection, record_ns, raw in reader.messages(connections=connections):
                msg = reader.deserialize(raw, connection.msgtype)
                kind = kind_of[connection.topic]
                stamp = msg.header.stamp
                stamps[kind].append(
                    record_ns if topics.receive_time else int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
                )
                rows[kind].append(ROWS[kind][connection.msgtype](msg))
    except (AnyReaderError, FileNotFoundError) as err:
        raise RawLogError(path, f"not a readable ROS1 (.bag) or ROS2 bag (folder with metadata.yaml): {err}") from None
    for kind, topic in names.items():
        if not stamps[kind]:
            raise RawLogError(path, f"topic {topic} ({kind}) holds no messages")
    t0 = topics.t0_ns if topics.t0_ns is not None else min(min(s) for s in stamps.values())
    out = {}
    for kind, topic in names.items():
        values = np.array(rows[kind], dtype=np.float64)
        if kind == "gt":
            values = np.column_stack([values[:, :6], quaternion_rpy(values[:, 6:], topics.yaw_min_rad)])
        t_s = (np.array(stamps[kind], dtype=np.int64) - t0) / 1e9  # one rounding: the float64 nearest the ns count
        out[kind] = np.column_stack([t_s, values])
        _check(path, topic, out[kind], COLUMNS[kind], may_be_missing=kind == "dvl")
    return out["imu"], out["dvl"], out["gt"]


def _connections(path: Path, reader: AnyReader, kind: str, topic: str) -> list:
    """Return the bag's connections of a topic, refusing a missing topic and a message type the stream cannot use."""
    found = [c for c in reader.connections if c.topic == topic]
    if not found:
        held = ", ".join(sorted(reader.topics)) or "no topics"
        raise RawLogError(path, f"no topic {topic} ({kind}) in the bag; it holds {held}")
    for c in found:
        if c.msgtype not in ROWS[kind]:
            want = " or ".join(ROWS[kind])
            raise RawLogError(path, f"topic {topic} ({kind}) holds {c.msgtype} messages, expected {want}")
    return found


def _check(path: Path, topic: str, values: np.ndarray, columns: list[str], may_be_missing: bool) -> None:
    """Refuse non-finite values (but in the DVL vector, which may be invalid) and times that do not increase;
    messages are counted from 1 in the topic's record order."""
    finite = np.isfinite(values)
    if may_be_missing:
        finite[:, 1:] = True
    if not finite.all():
        i, j = np.argwhere(~finite)[0]
        raise RawLogError(path, f"topic {topic}: message {i + 1} at {values[i, 0]:.10g} s: non-finite {columns[j]}")
    dt = np.diff(values[:, 0])
    if (dt <= 0).any():
        i = int(np.argmax(dt <= 0)) + 1
        what = "duplicates" if dt[i - 1] == 0 else "is before"
        raise RawLogError(
            path,
            f"topic {topic}: message {i + 1}'s time {values[i, 0]:.10g} s {what} the previous one's "
            f"{values[i - 1, 0]:.10g} s; timestamps must increase",
        )


def quaternion_rpy(q: np.ndarray, yaw_min_rad: float = 0.0) -> np.ndarray:
    """Return (N, 3) roll, pitch, yaw [rad] of (N, 4) quaternions (w, x, y, z) with R = Rz(yaw) Ry(pitch) Rx(roll).

    Yaw is wrapped into [yaw_min_rad, yaw_min_rad + 2 pi); pitch is in [-pi/2, pi/2]. A zero or
    non-finite quaternion gives NaN.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - x * z), -1.0, 1.0))
    yaw = yaw_min_rad + np.mod(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) - yaw_min_rad, 2 * np.pi)
    yaw = np.where(yaw >= yaw_min_rad + 2 * np.pi, yaw_min_rad, yaw)  # mod rounds a tiny negative up to 2 pi
    return np.column_stack([roll, pitch, yaw])
