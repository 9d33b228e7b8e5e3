"""ROS1 and ROS2 bags for tests, written with rosbags' own writers from a mission's arrays (the CSV path's)."""

from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from stbeamsnet.data.rawfiles import DVL_COLUMNS, GT_COLUMNS, IMU_COLUMNS, mission_files, read_csv
from stbeamsnet.data.rosbag import BagTopics

STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}


def mission_arrays(folder: Path, t_max_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (imu, dvl, gt) of a mission folder as ingest reads them, rows with time <= t_max_s."""
    paths = mission_files(folder)
    imu = read_csv(paths["IMU"], IMU_COLUMNS)
    dvl = read_csv(paths["DVL"], DVL_COLUMNS, may_be_missing=tuple(DVL_COLUMNS[1:]))
    gt = read_csv(paths["GT"], GT_COLUMNS)
    return tuple(a[a[:, 0] <= t_max_s] for a in (imu, dvl, gt))


def rpy_quaternion(rpy: np.ndarray) -> np.ndarray:
    """Return (N, 4) quaternions (w, x, y, z) of (N, 3) roll, pitch, yaw: q = q_z(yaw) q_y(pitch) q_x(roll)."""
    cr, cp, cy = np.cos(rpy / 2).T
    sr, sp, sy = np.sin(rpy / 2).T
    return np.column_stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def stamp_ns(t_s: np.ndarray, offset_ns: int = 0) -> list[int]:
    """Return integer nanosecond stamps of times in seconds, as a driver would log them."""
    return [offset_ns + round(t * 1e9) for t in t_s]


class Messages:
    """Builds the messages of one typestore (ROS1 headers carry a seq, ROS2 headers do not)."""

    def __init__(self, version: int):
        self.ts = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
        self.version = version

    def header(self, ns: int):
        T = self.ts.types
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        extra = {"seq": 0} if self.version == 1 else {}
        return T["std_msgs/msg/Header"](**extra, stamp=stamp, frame_id="base_link")

    def vec(self, v):
        return self.ts.types["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def imu(self, ns: int, row):
        T = self.ts.types
        q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
        cov = np.zeros(9)
        return T["sensor_msgs/msg/Imu"](
            header=self.header(ns),
            orientation=q,
            orientation_covariance=cov,
            angular_velocity=self.vec(row[3:6]),
            angular_velocity_covariance=cov,
            linear_acceleration=self.vec(row[0:3]),
            linear_acceleration_covariance=cov,
        )

    def twist(self, ns: int, row):
        T = self.ts.types
        return T["geometry_msgs/msg/TwistStamped"](
            self.header(ns), T["geometry_msgs/msg/Twist"](self.vec(row), self.vec([0, 0, 0]))
        )

    def twist_covariance(self, ns: int, row):
        T = self.ts.types
        twist = T["geometry_msgs/msg/Twist"](self.vec(row), self.vec([0, 0, 0]))
        return T["geometry_msgs/msg/TwistWithCovarianceStamped"](
            self.header(ns), T["geometry_msgs/msg/TwistWithCovariance"](twist, np.zeros(36))
        )

    def odometry(self, ns: int, row):
        T = self.ts.types
        w, x, y, z = rpy_quaternion(np.asarray(row[6:9])[None])[0]
        pose = T["geometry_msgs/msg/Pose"](
            T["geometry_msgs/msg/Point"](x=row[0], y=row[1], z=row[2]),
            T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
        )
        twist = T["geometry_msgs/msg/Twist"](self.vec(row[3:6]), self.vec([0, 0, 0]))
        return T["nav_msgs/msg/Odometry"](
            self.header(ns),
            "body",
            T["geometry_msgs/msg/PoseWithCovariance"](pose, np.zeros(36)),
            T["geometry_msgs/msg/TwistWithCovariance"](twist, np.zeros(36)),
        )


def write_topics(out: Path, streams: dict, version: int = 2, storage: str = "sqlite3") -> Path:
    """Return out after writing {topic: (msgtype, [(record_ns, message), ...])} as a bag, in record order."""
    ts = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    writer = Writer1(out) if version == 1 else Writer2(out, version=9, storage_plugin=STORAGES[storage])
    serialize = ts.serialize_ros1 if version == 1 else ts.serialize_cdr
    with writer:
        records = []
        for topic, (msgtype, messages) in streams.items():
            connection = writer.add_connection(topic, msgtype, typestore=ts)
            records += [(ns, i, connection, msgtype, msg) for i, (ns, msg) in enumerate(messages)]
        for ns, _, connection, msgtype, msg in sorted(records, key=lambda r: (r[0], r[1], r[2].id)):
            writer.write(connection, ns, serialize(msg, msgtype))
    return out


def mission_streams(
    arrays,
    topics: BagTopics | None = None,
    version: int = 2,
    offset_ns: int = 0,
    latency_ns: int = 0,
    dvl_covariance: bool = False,
) -> dict:
    """Return write_topics' {topic: (msgtype, [(record_ns, message), ...])} of (imu, dvl, gt) arrays (topics
    BagTopics()'s by default): header stamps offset_ns + round(t * 1e9), recorded latency_ns later; the DVL as
    TwistWithCovarianceStamped where dvl_covariance."""
    imu, dvl, gt = arrays
    topics = topics or BagTopics()
    m = Messages(version)
    dvl_type = "geometry_msgs/msg/TwistWithCovarianceStamped" if dvl_covariance else "geometry_msgs/msg/TwistStamped"
    streams = {}
    for topic, msgtype, make, a in (
        (topics.imu, "sensor_msgs/msg/Imu", m.imu, imu),
        (topics.dvl, dvl_type, m.twist_covariance if dvl_covariance else m.twist, dvl),
        (topics.gt, "nav_msgs/msg/Odometry", m.odometry, gt),
    ):
        ns = stamp_ns(a[:, 0], offset_ns)
        streams[topic] = (msgtype, [(s + latency_ns, make(s, row)) for s, row in zip(ns, a[:, 1:])])
    return streams


def write_bag(arrays, out: Path, topics: BagTopics | None = None, version: int = 2, storage: str = "sqlite3", **kw):
    """Return out after writing (imu, dvl, gt) arrays as a bag; kw as mission_streams takes them."""
    return write_topics(out, mission_streams(arrays, topics, version, **kw), version, storage)
