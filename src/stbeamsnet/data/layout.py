"""A vehicle's raw-log layout (conf/layout/<name>.yaml): where each stream is, its columns, units and frames.

Ingest turns every layout into the same three arrays, in SI units and the canonical column order of
`rawfiles` (IMU: time, specific force x y z, rates x y z; DVL: time, velocity x y z in the DVL's axes; GT:
time, the two geodetic coordinates and altitude, NED velocity, roll pitch yaw), so everything after ingest
is the same for every vehicle. `snapir` is the public Snapir logs' layout and the simulator's. A CSV layout
names a mission's three files and their columns; a `rosbag` layout names a bag per mission and its topics
(data/rosbag.py). A DVL may log its four beam velocities instead of the vector: the vector is then their
least-squares solution with the declared beam geometry, and an epoch with an invalid beam is invalid.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from stbeamsnet.data.beams import least_squares_velocity
from stbeamsnet.errors import ConfigError

POSITIONS = ("lon_lat_alt_rad",)  # what a bag's odometry position may hold
G_MPS2 = 9.80665  # standard gravity: an accelerometer in g or mg
UNITS = {
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9},
    "acc": {"m/s^2": 1.0, "g": G_MPS2, "mg": G_MPS2 * 1e-3},
    "rate": {"rad/s": 1.0, "deg/s": math.pi / 180},
    "speed": {"m/s": 1.0, "cm/s": 1e-2, "mm/s": 1e-3},
    "angle": {"rad": 1.0, "deg": math.pi / 180},
}


@dataclass(frozen=True)
class ImuLayout:
    file: str = "IMU_trajectory{k}.csv"  # a mission's IMU log, {k} its number
    time: str = "Time [s]"
    acc: tuple[str, ...] = ("ACC X [m/s^2]", "ACC Y [m/s^2]", "ACC Z [m/s^2]")  # specific force, body x y z
    acc_unit: str = "m/s^2"  # m/s^2 | g | mg
    gyro: tuple[str, ...] = ("GYRO X [rad/s]", "GYRO Y [rad/s]", "GYRO Z [rad/s]")
    gyro_unit: str = "rad/s"  # rad/s | deg/s


@dataclass(frozen=True)
class DvlLayout:
    file: str = "DVL_trajectory{k}.csv"
    time: str = "Time [s]"
    velocity: tuple[str, ...] = ("DVL X [m/s]", "DVL Y [m/s]", "DVL Z [m/s]")  # the vector in the DVL's axes
    beams: tuple[str, ...] = ()  # or the four beam velocities, beam i at azimuth (i - 1) 90 deg + 45 deg
    unit: str = "m/s"  # of the vector or the beams: m/s | cm/s | mm/s
    beam_theta_deg: float = 20.0  # the beams' tilt from the vertical (Teledyne RDI: 20 or 30)
    # The DVL's rotation to the IMU's body frame (v_imu = R v_dvl), rows of R; [] when not declared, and then
    # dataset.levelling.axes are chosen from the data. Declared, the IMU is turned into the DVL's axes.
    rotation: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True)
class GtLayout:
    file: str = "GT_trajectory{k}.csv"
    time: str = "Time [s]"
    # Geodetic position as two angles and an altitude. The Snapir logs call their latitude "Longitude"; the
    # navigate stage reads the order from the GT velocity, so a layout names the columns as its files label them.
    position: tuple[str, ...] = ("Longitude [rad]", "Latitude [rad]", "Altitude [m]")
    position_unit: str = "rad"  # of the two angles: rad | deg (altitude in m)
    velocity: tuple[str, ...] = ("V North [m/s]", "V East [m/s]", "V Down [m/s]")  # NED
    velocity_unit: str = "m/s"
    attitude: tuple[str, ...] = ("Roll [rad]", "Pitch [rad]", "Yaw [rad]")
    attitude_unit: str = "rad"


@dataclass(frozen=True)
class BagTopics:
    """Where a mission's bag holds its streams (data/rosbag.py), and how its stamps and fields read."""

    imu: str = "/imu/data"  # sensor_msgs/msg/Imu
    dvl: str = "/dvl/twist"  # geometry_msgs/msg/TwistStamped or TwistWithCovarianceStamped, the DVL's axes
    gt: str = "/gt/odometry"  # nav_msgs/msg/Odometry
    position: str = "lon_lat_alt_rad"  # what pose.pose.position holds; local ENU/NED is not supported yet
    receive_time: bool = False  # False: the header stamp; True: the time the bag recorded the message
    t0_ns: int | None = 0  # subtracted from every stamp; None: the earliest stamp of the three topics
    yaw_min_rad: float = 0.0  # yaw lies in [yaw_min_rad, yaw_min_rad + 2 pi); -pi gives atan2's range

    def __post_init__(self):
        if self.position not in POSITIONS:
            raise ConfigError(
                f"rosbag: position {self.position!r} is not supported; only 'lon_lat_alt_rad' (odometry "
                "position = longitude, latitude [rad], altitude [m], as the Snapir GT), a local ENU/NED is not yet"
            )
        if len({self.imu, self.dvl, self.gt}) < 3:
            raise ConfigError(
                f"rosbag: imu, dvl and gt need topics of their own, got {self.imu}, {self.dvl}, {self.gt}"
            )


@dataclass(frozen=True)
class Layout:
    name: str = "snapir"
    format: str = "csv"  # csv: three files per mission folder; rosbag: one bag per mission
    mission: str = "Trajectory{k}"  # a mission's folder (csv) or bag (rosbag: ROS1 .bag file or ROS2 folder)
    time_unit: str = "s"  # of every time column: s | ms | us | ns
    imu: ImuLayout = field(default_factory=ImuLayout)
    dvl: DvlLayout = field(default_factory=DvlLayout)
    gt: GtLayout = field(default_factory=GtLayout)
    bag: BagTopics = field(default_factory=BagTopics)

    def __post_init__(self):
        check_layout(self)

    def mission_re(self) -> re.Pattern:
        """Return the pattern of a mission's folder or bag name; group 1 is its number k."""
        return re.compile(re.escape(self.mission).replace(re.escape("{k}"), r"(\d+)"))

    def columns(self, kind: str) -> list[str]:
        """Return the columns read from a stream's file, in the canonical order of `rawfiles`."""
        if kind == "IMU":
            return [self.imu.time, *self.imu.acc, *self.imu.gyro]
        if kind == "DVL":
            return [self.dvl.time, *(self.dvl.beams or self.dvl.velocity)]
        return [self.gt.time, *self.gt.position, *self.gt.velocity, *self.gt.attitude]

    def scale(self, kind: str) -> np.ndarray:
        """Return the factors that take a stream's columns to SI units (time in s, angles in rad)."""
        t = UNITS["time"][self.time_unit]
        if kind == "IMU":
            return np.array([t, *[UNITS["acc"][self.imu.acc_unit]] * 3, *[UNITS["rate"][self.imu.gyro_unit]] * 3])
        if kind == "DVL":
            return np.array([t, *[UNITS["speed"][self.dvl.unit]] * len(self.dvl.beams or self.dvl.velocity)])
        angle = UNITS["angle"][self.gt.position_unit]
        speed, att = UNITS["speed"][self.gt.velocity_unit], UNITS["angle"][self.gt.attitude_unit]
        return np.array([t, angle, angle, 1.0, speed, speed, speed, att, att, att])


def check_layout(layout: Layout) -> None:
    """Raise ConfigError naming the key of a layout value that no reader can use."""
    key = f"layout ({layout.name})"
    if layout.format not in ("csv", "rosbag"):
        raise ConfigError(f"{key}.format must be csv or rosbag, got {layout.format!r}")
    if layout.mission.count("{k}") != 1:
        raise ConfigError(f"{key}.mission must hold {{k}} once (the mission's number), got {layout.mission!r}")
    units = [
        ("time_unit", layout.time_unit, "time"),
        ("imu.acc_unit", layout.imu.acc_unit, "acc"),
        ("imu.gyro_unit", layout.imu.gyro_unit, "rate"),
        ("dvl.unit", layout.dvl.unit, "speed"),
        ("gt.position_unit", layout.gt.position_unit, "angle"),
        ("gt.velocity_unit", layout.gt.velocity_unit, "speed"),
        ("gt.attitude_unit", layout.gt.attitude_unit, "angle"),
    ]
    for name, unit, kind in units:
        if unit not in UNITS[kind]:
            raise ConfigError(f"{key}.{name}: unknown unit {unit!r} (known: {', '.join(UNITS[kind])})")
    triples = ("imu.acc", "imu.gyro", "dvl.velocity", "gt.position", "gt.velocity", "gt.attitude")
    for name in triples:
        stream, field_name = name.split(".")
        columns = getattr(getattr(layout, stream), field_name)
        if len(columns) != 3:
            raise ConfigError(f"{key}.{name} must name 3 columns (x, y, z, in that order), got {len(columns)}")
    if layout.dvl.beams and len(layout.dvl.beams) != 4:
        raise ConfigError(f"{key}.dvl.beams must name the 4 beam columns or none, got {len(layout.dvl.beams)}")
    if not 0 < layout.dvl.beam_theta_deg < 90:
        raise ConfigError(f"{key}.dvl.beam_theta_deg must be between 0 and 90, got {layout.dvl.beam_theta_deg}")
    if layout.dvl.rotation:
        r = np.asarray(layout.dvl.rotation, dtype=float)
        if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ConfigError(f"{key}.dvl.rotation must be a 3 x 3 rotation matrix (rows), got {layout.dvl.rotation}")


def dvl_vectors(values: np.ndarray, layout: Layout, sentinels: tuple[float, ...], tol: float) -> np.ndarray:
    """Return the DVL rows (M, 4) as time and vector: the beams' least-squares vector where the layout logs
    beams, NaN where a beam is missing or at a sentinel (an invalid beam makes the epoch an outage)."""
    if not layout.dvl.beams:
        return values
    y = values[:, 1:5]
    bad = ~np.isfinite(y).all(axis=1)
    for s in sentinels:
        bad |= (np.abs(y - s) <= tol).any(axis=1)
    v = least_squares_velocity(np.nan_to_num(y), layout.dvl.beam_theta_deg)
    v[bad] = np.nan
    return np.column_stack([values[:, 0], v])


def to_dvl_axes(imu: np.ndarray, layout: Layout) -> np.ndarray:
    """Return the IMU rows with the specific force and rates turned into the DVL's axes, where the layout
    declares the DVL's rotation (R^T of each vector); as they are otherwise."""
    if not layout.dvl.rotation:
        return imu
    r = np.asarray(layout.dvl.rotation, dtype=np.float64)
    return np.column_stack([imu[:, 0], imu[:, 1:4] @ r, imu[:, 4:7] @ r])  # rows: (R^T x)^T = x^T R
