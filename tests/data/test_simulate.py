import dataclasses
import math

import numpy as np
import pytest

from stbeamsnet.data import sensors as sim
from stbeamsnet.data.ingest import IngestConfig, read_mission
from stbeamsnet.data.rawfiles import DVL_COLUMNS, GT_COLUMNS, IMU_COLUMNS
from stbeamsnet.data.sensors import mission_rng, simulate_mission, write_missions
from stbeamsnet.data.simulate import SimConfig, kinematics
from stbeamsnet.errors import ConfigError
from stbeamsnet.frames import earth_radii_m, gravity_mps2, rotation_nb

# No sensor errors and no Earth rotation: the logs are the motion itself.
CLEAN = dict(
    acc_bias_mps2=0.0,
    gyro_bias_rps=0.0,
    acc_scale_factor=0.0,
    gyro_scale_factor=0.0,
    acc_noise_mps2=(0.0, 0.0, 0.0),
    gyro_noise_rps=(0.0, 0.0, 0.0),
    dvl_noise_mps=(0.0, 0.0, 0.0),
    imu_decimals=None,
    earth_rotation=False,
)
# A busy mission: a turn, a speed change and a depth change at every leg boundary.
BUSY = dict(leg_s=(15.0, 15.0), p_turn=(1.0, 1.0), p_speed_change=(1.0, 1.0), p_depth_change=(1.0, 1.0))


def skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def test_files_are_the_raw_layout_and_pass_ingest(tmp_path):
    folders = write_missions(SimConfig(n_missions=2, duration_s=30.0), seed=3, out_dir=tmp_path / "raw")
    assert [f.name for f in folders] == ["Trajectory1", "Trajectory2"]
    for k, folder in enumerate(folders, start=1):
        for kind, columns, rows in (("IMU", IMU_COLUMNS, 3000), ("DVL", DVL_COLUMNS, 30), ("GT", GT_COLUMNS, 30)):
            lines = (folder / f"{kind}_trajectory{k}.csv").read_text().splitlines()
            assert lines[0] == ",".join(columns)
            assert len(lines) == rows + 1
            first, last = lines[1].split(","), lines[-1].split(",")
            assert float(first[0]) == 0.0 and float(last[0]) == pytest.approx(30.0)
        table = read_mission(folder, IngestConfig())
        assert len(table) == 29


def test_mission_depends_on_seed_and_index_only(tmp_path):
    write_missions(SimConfig(n_missions=1, duration_s=20.0), seed=5, out_dir=tmp_path / "one")
    write_missions(SimConfig(n_missions=2, duration_s=20.0), seed=5, out_dir=tmp_path / "two")
    write_missions(SimConfig(n_missions=1, duration_s=20.0), seed=6, out_dir=tmp_path / "other")
    for kind in ("IMU", "DVL", "GT"):
        name = f"Trajectory1/{kind}_trajectory1.csv"
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes()
        assert (tmp_path / "one" / name).read_bytes() != (tmp_path / "other" / name).read_bytes()
    assert (tmp_path / "two/Trajectory2/DVL_trajectory2.csv").read_bytes() != (
        tmp_path / "two/Trajectory1/DVL_trajectory1.csv"
    ).read_bytes()


def test_failure_leaves_no_partial_output(tmp_path, monkeypatch):
    real = sim.simulate_mission
    calls = []

    def fail_on_second(cfg, rng):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("disk full")
        return real(cfg, rng)

    monkeypatch.setattr(sim, "simulate_mission", fail_on_second)
    with pytest.raises(RuntimeError):
        write_missions(SimConfig(n_missions=3, duration_s=10.0), seed=0, out_dir=tmp_path / "raw")
    assert not (tmp_path / "raw").exists()
    assert list(tmp_path.iterdir()) == []


def test_specific_force_is_dvb_dt_plus_w_cross_vb_minus_g():
    cfg = SimConfig(duration_s=90.0, earth_rotation=False, **BUSY)
    traj = simulate_mission(cfg, mission_rng(1, 1)).trajectory
    t, eps = np.linspace(1.0, 89.0, 4001), 1e-4
    k, v_plus, v_minus = kinematics(traj, t), kinematics(traj, t + eps)["v_b"], kinematics(traj, t - eps)["v_b"]
    g_b = np.einsum("mji,j->mi", rotation_nb(*k["euler"].T), [0.0, 0.0, gravity_mps2(cfg.lat0_rad)])
    expected = (v_plus - v_minus) / (2 * eps) + np.cross(k["w_nb_b"], k["v_b"]) - g_b
    np.testing.assert_allclose(k["f_b"], expected, atol=1e-4)
    # The motion is not trivial: turns, speed and depth changes make every term count.
    assert np.abs(np.cross(k["w_nb_b"], k["v_b"])).max() > 0.3
    assert np.abs((v_plus - v_minus) / (2 * eps)).max() > 0.3


def test_gyro_integrates_to_the_attitude_history():
    cfg = SimConfig(duration_s=60.0, **CLEAN, **BUSY)
    m = simulate_mission(cfg, mission_rng(2, 1))
    truth = kinematics(m.trajectory, m.t_imu_s)
    R = rotation_nb(*truth["euler"][:1].T)[0]
    dt = np.diff(m.t_imu_s)
    for i in range(len(dt)):  # exact rotation over each step at the mean rate
        theta = 0.5 * (m.gyro_rps[i] + m.gyro_rps[i + 1]) * dt[i]
        a = np.linalg.norm(theta)
        S = skew(theta)
        R = R @ (np.eye(3) + math.sin(a) / a * S + (1 - math.cos(a)) / a**2 * S @ S)
    np.testing.assert_allclose(R, rotation_nb(*truth["euler"][-1:].T)[0], atol=1e-5)
    assert np.ptp(np.unwrap(truth["euler"][:, 2])) > 1.0  # it did turn


def test_logged_imu_carries_each_dvl_interval_within_sensor_noise():
    """Strapdown of the written IMU samples from the true state at t_i reproduces the truth 1 s later."""
    cfg = SimConfig(duration_s=60.0, **BUSY)  # every sensor error and the Earth's rotation on
    m = simulate_mission(cfg, mission_rng(4, 1))
    truth = kinematics(m.trajectory, m.t_imu_s)
    g_n = np.array([0.0, 0.0, gravity_mps2(cfg.lat0_rad)])
    errors, body_only = [], []
    for start in range(0, len(m.t_imu_s) - 100, 250):
        R = rotation_nb(*truth["euler"][start : start + 1].T)[0]
        v = truth["v_n"][start].copy()
        v_b = truth["v_b"][start].copy()  # integrated as if the body frame did not turn
        for i in range(start, start + 100):
            dt = m.t_imu_s[i + 1] - m.t_imu_s[i]
            theta = 0.5 * (m.gyro_rps[i] + m.gyro_rps[i + 1]) * dt
            a = np.linalg.norm(theta)
            S = skew(theta)
            R_next = R @ (np.eye(3) + math.sin(a) / a * S + (1 - math.cos(a)) / a**2 * S @ S)
            v = v + (0.5 * (R @ m.acc_mps2[i] + R_next @ m.acc_mps2[i + 1]) + g_n) * dt
            v_b = v_b + (0.5 * (m.acc_mps2[i] + m.acc_mps2[i + 1]) + R.T @ g_n) * dt
            R = R_next
        errors.append(np.linalg.norm(v - truth["v_n"][start + 100]))
        body_only.append(np.linalg.norm(v_b - truth["v_b"][start + 100]))
    assert max(errors) < 0.01  # noise, bias, Coriolis: a few mm/s over one second
    assert np.mean(errors) < 0.005
    assert max(body_only) > 0.1  # without w x v_b the turns do not add up


def test_sensor_errors_are_parameters():
    cfg = SimConfig(duration_s=40.0, **CLEAN)
    m = simulate_mission(cfg, mission_rng(0, 1))
    imu, dvl = kinematics(m.trajectory, m.t_imu_s), kinematics(m.trajectory, m.t_dvl_s)
    np.testing.assert_array_equal(m.acc_mps2, imu["f_b"])
    np.testing.assert_array_equal(m.gyro_rps, imu["w_nb_b"])
    np.testing.assert_array_equal(m.dvl_mps, dvl["v_b"])

    noisy = dataclasses.replace(cfg, duration_s=2000.0, dvl_noise_mps=(0.01, 0.02, 0.03), imu_decimals=4)
    m = simulate_mission(noisy, mission_rng(0, 1))
    error = m.dvl_mps - kinematics(m.trajectory, m.t_dvl_s)["v_b"]
    np.testing.assert_allclose(error.std(axis=0), [0.01, 0.02, 0.03], rtol=0.1)
    np.testing.assert_allclose(m.acc_mps2 * 1e4, np.round(m.acc_mps2 * 1e4), atol=1e-6)


def test_imu_noise_grows_with_speed_squared():
    stds = []
    for speed in (1.0, 2.0):
        cfg = SimConfig(
            duration_s=60.0,
            **{**CLEAN, "acc_noise_mps2": (0.02, 0.02, 0.02)},
            speed_levels_mps=(speed,),
            p_turn=(0.0, 0.0),
            noise_speed_mps=2.0,
        )
        m = simulate_mission(cfg, mission_rng(0, 1))
        stds.append((m.acc_mps2 - kinematics(m.trajectory, m.t_imu_s)["f_b"]).std())
    assert stds[1] == pytest.approx(0.02, rel=0.1)
    assert stds[1] / stds[0] == pytest.approx(4.0, rel=0.1)


def test_earth_rotation_reaches_gyro_and_accelerometer():
    on = SimConfig(duration_s=30.0, **{**CLEAN, "earth_rotation": True})
    traj = simulate_mission(on, mission_rng(0, 1)).trajectory
    k = kinematics(traj, np.linspace(0, 30, 301))
    extra_rate = np.linalg.norm(k["w_ib_b"] - k["w_nb_b"], axis=1)
    np.testing.assert_allclose(extra_rate, 7.292115e-5, rtol=0.01)  # transport rate is ~1e-7
    off = kinematics(
        simulate_mission(dataclasses.replace(on, earth_rotation=False), mission_rng(0, 1)).trajectory,
        np.linspace(0, 30, 301),
    )
    coriolis = np.linalg.norm(k["f_b"] - off["f_b"], axis=1)
    speed = np.linalg.norm(k["v_n"], axis=1)
    assert (coriolis <= 2.01 * 7.292115e-5 * speed).all() and coriolis.max() > 1.5 * 7.292115e-5 * speed.min()


def test_ground_truth_is_the_same_motion():
    cfg = SimConfig(duration_s=120.0, **BUSY)
    m = simulate_mission(cfg, mission_rng(7, 1))
    lon, lat, alt, vel, yaw = m.gt[:, 0], m.gt[:, 1], m.gt[:, 2], m.gt[:, 3:6], m.gt[:, 8]
    # The position is the integral of the velocity (checked at 100 Hz: the roll mode rings at 0.4 Hz).
    t = np.linspace(0.0, 120.0, 12001)
    k = kinematics(m.trajectory, t)
    steps = 0.5 * (k["v_n"][1:] + k["v_n"][:-1]) * np.diff(t)[:, None]
    np.testing.assert_allclose(k["ned_m"][1:] - k["ned_m"][0], np.cumsum(steps, axis=0), atol=2e-3)
    # GT columns: geodetic position of that path, NED velocity, attitude.
    at_dvl = kinematics(m.trajectory, m.t_dvl_s)
    r_m, r_n = earth_radii_m(cfg.lat0_rad)
    north = (lat - cfg.lat0_rad) * (r_m + alt)
    east = (lon - cfg.lon0_rad) * (r_n + alt) * math.cos(cfg.lat0_rad)
    np.testing.assert_allclose(np.column_stack([north, east, -alt]), at_dvl["ned_m"], atol=1e-3)
    np.testing.assert_allclose(vel, at_dvl["v_n"], atol=1e-9)
    # The DVL is the GT velocity seen from the body, plus its own noise (std 5 .. 7 mm/s).
    R = rotation_nb(m.gt[:, 6], m.gt[:, 7], yaw)
    np.testing.assert_allclose(np.einsum("mji,mj->mi", R, vel), m.dvl_mps, atol=0.04)
    assert ((yaw >= 0) & (yaw < 2 * np.pi)).all()
    assert (alt < 0).all()  # always below the surface


def test_motion_stays_in_the_snapir_envelope():
    cfg = SimConfig(duration_s=400.0)
    for k in (1, 2, 3):
        m = simulate_mission(cfg, mission_rng(42, k))
        truth = kinematics(m.trajectory, m.t_imu_s)
        speed = np.linalg.norm(m.dvl_mps, axis=1)
        assert 0.8 < speed.min() and speed.max() < 3.2
        depth = -m.gt[:, 2]
        assert depth.min() > 2.0 and depth.max() < 38.0
        assert np.abs(np.degrees(truth["euler"][:, :2])).max() < 30
        assert np.abs(truth["w_nb_b"][:, 2]).max() < 0.4
        # Sway through the water follows the yaw rate with the configured length.
        r = truth["w_nb_b"][:, 2]
        slope = np.polyfit(r, truth["v_w_b"][:, 1], 1)[0]
        assert slope == pytest.approx(-cfg.sway_per_yaw_rate_m, rel=0.01)


@pytest.mark.parametrize(
    "change, key",
    [
        (dict(n_missions=0), "n_missions"),
        (dict(duration_s=1.0), "duration_s"),
        (dict(dt_s=0.5), "dt_s"),
        (dict(speed_levels_mps=(0.0, 2.0)), "speed_levels"),
        (dict(depth_m=(-1.0, 10.0)), "depth_m"),
    ],
)
def test_impossible_config_is_refused_by_name(change, key):
    with pytest.raises(ConfigError, match=f"simulate.{key}"):
        simulate_mission(SimConfig(**change), mission_rng(0, 1))
