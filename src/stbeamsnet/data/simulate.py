"""The simulate stage's motion: physics-consistent synthetic Snapir-like missions (`sensors` writes their logs).

A mission is a plan of legs (speed levels, turns, gentle arcs, depth changes) flown by simple
autopilots: a heading loop with a yaw-rate limit, a speed loop with an acceleration limit and a
speed loss in turns, a depth loop that commands pitch, and a lightly damped roll that leans into
turns and rings when the rudder kicks. Currents and slow random disturbances act on top. The vehicle
state is integrated with RK4 and read at any instant by cubic Hermite interpolation, so the IMU,
the DVL and the ground truth are all views of one motion:

- DVL: body velocity over ground v_b = v_w + R^T c_n (v_w through the water, c_n the current);
- accelerometer: specific force f_b = R^T (a_n - g_n + (2 w_ie + w_en) x v_n), which is
  dv_b/dt + w_b x v_b - g_b plus the Coriolis term of the rotating Earth;
- gyro: w_b from the Euler angles and their rates, plus the Earth and transport rates;
- GT: position, NED velocity over ground and attitude, without error.

Through the water the vehicle sways and heaves with its rates, v_w = [u, -L_r r, -L_q q]: on the
real Snapir logs DVL Y goes with -3.0 .. -4.4 m (median -3.3) times the yaw rate, DVL Z with
-1.7 .. -2.9 m (median -2.3) times the pitch rate. The defaults are tuned so that simulated missions
fall inside the range of the real logs (../shared/data/snapir-akit) on every statistic that
`python -m pipeline.calibrate` measures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stbeamsnet.errors import ConfigError
from stbeamsnet.frames import EARTH_RATE_RPS, earth_radii_m, gravity_mps2, rotation_nb

N_STATES = 10  # north, east, down [m], u [m/s], then psi, theta, phi and their rates [rad, rad/s]


@dataclass(frozen=True)
class SimConfig:
    n_missions: int = 9
    duration_s: float = 400.0
    imu_rate_hz: float = 100.0
    dvl_rate_hz: float = 1.0  # GT is written at the DVL epochs, as in the real logs
    dt_s: float = 0.05  # RK4 step; the fastest dynamics: 0.5 s yaw lag, 2.5 rad/s roll
    # Mission plan. Each mission draws its own style (leg length, event odds) from these ranges.
    leg_s: tuple[float, float] = (15.0, 100.0)  # mean leg length of a mission
    speed_levels_mps: tuple[float, ...] = (1.5, 2.0, 2.3, 2.6)  # the plateaus of the real logs
    p_speed_change: tuple[float, float] = (0.15, 0.75)
    p_turn: tuple[float, float] = (0.3, 1.0)
    turn_deg: tuple[float, float] = (30.0, 200.0)  # heading change of one turn, either side
    arc_rate_rps: float = 0.03  # legs are gentle arcs of up to this yaw rate
    p_depth_change: tuple[float, float] = (0.0, 0.4)
    depth_change_m: tuple[float, float] = (2.0, 15.0)  # size of one depth change, either way
    depth_m: tuple[float, float] = (4.0, 35.0)  # the depths a mission keeps to
    # Autopilots and vehicle response.
    yaw_rate_max_rps: tuple[float, float] = (0.2, 0.33)  # per mission; turn peaks of the real logs
    heading_tau_s: float = 4.0  # heading error -> yaw-rate command
    yaw_rate_tau_s: float = 0.5  # yaw-rate lag behind its command
    speed_tau_s: float = 5.0
    accel_max_mps2: float = 0.15
    turn_speed_loss_s: float = 2.0  # du/dt loses this * u * psi_dot^2 in a turn (drag)
    pitch_max_deg: tuple[float, float] = (10.0, 20.0)  # per mission; dives and climbs of the real logs
    depth_band_m: float = 3.0  # depth error at which the pitch command nears its limit
    pitch_wn_rps: float = 1.0
    pitch_zeta: float = 0.8
    roll_trim_deg: tuple[float, float] = (-2.0, 0.5)
    roll_per_yaw_rate_s: float = 0.22  # roll into a turn [rad per rad/s]
    roll_per_yaw_accel_s2: float = -0.3  # the rudder's roll kick at a turn's start [rad per rad/s^2]
    roll_wn_rps: float = 2.5  # the lightly damped roll mode a turn sets ringing
    roll_zeta: float = 0.15
    sway_per_yaw_rate_m: float = 3.4  # L_r: sway through the water v = -L_r r
    heave_per_pitch_rate_m: float = 2.4  # L_q: heave through the water w = -L_q q
    # Disturbances: smooth random sums of sinusoids, and the sea current.
    wave_period_s: tuple[float, float] = (6.0, 40.0)
    yaw_wave_rps: float = 0.004  # std added to the yaw-rate command
    pitch_wave_deg: float = 0.3  # std added to the pitch command
    roll_wave_deg: float = 1.0  # slow roll wander: the real ACC Y drifts by ~0.2 m/s^2
    roll_period_s: tuple[float, float] = (30.0, 200.0)
    heave_wave_mps: float = 0.025  # std of a heave through the water (DVL Z ripple)
    heave_period_s: tuple[float, float] = (4.0, 8.0)
    current_mps: tuple[float, float] = (0.1, 0.4)  # mean horizontal current, any direction
    current_drift_mps: float = 0.03  # std of its slow change over the mission
    current_period_s: tuple[float, float] = (300.0, 1500.0)
    # Where on Earth (off Haifa, as the real logs): gravity, Earth rate, geodetic GT.
    lat0_rad: float = 0.60898
    lon0_rad: float = 0.57334
    start_offset_m: float = 500.0  # each mission starts up to this far from (lat0, lon0)
    earth_rotation: bool = True  # Earth rate in the gyro, Coriolis in the accelerometer
    # Phins-like IMU errors: biases and scale factors per mission, noise per sample.
    acc_bias_mps2: float = 5e-4
    gyro_bias_rps: float = 5e-8
    acc_scale_factor: float = 1e-4
    gyro_scale_factor: float = 1e-5
    acc_noise_mps2: tuple[float, float, float] = (0.015, 0.022, 0.018)  # std at noise_speed_mps
    gyro_noise_rps: tuple[float, float, float] = (6e-4, 3.3e-4, 2.6e-4)
    noise_speed_mps: float = 2.0  # vibration noise scales with (u / noise_speed_mps)^2
    imu_decimals: int | None = 4  # the exported IMU files keep 4 decimals
    dvl_noise_mps: tuple[float, float, float] = (0.005, 0.007, 0.007)


@dataclass(frozen=True)
class Plan:
    """The commands and per-mission constants of one mission (all drawn from the generator)."""

    steps: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]  # channel -> (start_s, delta, length_s)
    start: dict[str, float]  # command -> value at t = 0; current_n, current_e -> mean
    yaw_rate_max_rps: float
    pitch_max_rad: float
    roll_trim_rad: float
    waves: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]  # channel -> (amplitude, omega, phase)
    start_ne_m: tuple[float, float]


@dataclass(frozen=True)
class Trajectory:
    """The integrated vehicle state at the RK4 nodes, with its time derivative there."""

    t_s: np.ndarray  # (n,)
    x: np.ndarray  # (n, N_STATES)
    xdot: np.ndarray  # (n, N_STATES)
    plan: Plan
    cfg: SimConfig


# ---------------------------------------------------------------- plan


def _uniform(rng: np.random.Generator, bounds) -> float:
    """Return a uniform draw between the two bounds."""
    return float(rng.uniform(bounds[0], bounds[1]))


def _waves(rng: np.random.Generator, std: float, period_s, n: int = 4) -> tuple[np.ndarray, ...]:
    """Return (amplitude, omega, phase) of n sinusoids whose sum has standard deviation std."""
    period = np.exp(rng.uniform(np.log(period_s[0]), np.log(period_s[1]), n))
    return np.full(n, std * math.sqrt(2.0 / n)), 2 * np.pi / period, rng.uniform(0, 2 * np.pi, n)


def plan_mission(cfg: SimConfig, rng: np.random.Generator) -> Plan:
    """Return a random mission plan: legs with speed, turn, arc and depth commands."""
    leg_mean = _uniform(rng, cfg.leg_s)
    p_speed, p_turn, p_depth = (_uniform(rng, p) for p in (cfg.p_speed_change, cfg.p_turn, cfg.p_depth_change))
    levels = np.asarray(cfg.speed_levels_mps, dtype=float)
    start = {"u": float(rng.choice(levels)), "psi": float(rng.uniform(0, 2 * np.pi)), "z": _uniform(rng, cfg.depth_m)}
    steps = {name: ([], [], []) for name in ("u", "psi", "z")}

    def add(name, t0, delta, length):
        for column, value in zip(steps[name], (t0, delta, length)):
            column.append(value)

    t, u, z = 0.0, start["u"], start["z"]
    while t < cfg.duration_s:
        leg = leg_mean * rng.uniform(0.5, 1.5)
        add("psi", t, rng.uniform(-1, 1) * cfg.arc_rate_rps * leg, leg)  # a gentle arc over the leg
        t += leg
        if t >= cfg.duration_s:
            break
        if rng.random() < p_turn:
            add("psi", t, rng.choice([-1, 1]) * np.deg2rad(_uniform(rng, cfg.turn_deg)), 1.0)
        if rng.random() < p_speed and len(levels) > 1:
            new = float(rng.choice(levels[levels != u]))
            add("u", t, new - u, 1.0)
            u = new
        if rng.random() < p_depth:
            new = z + rng.choice([-1, 1]) * _uniform(rng, cfg.depth_change_m)
            if not cfg.depth_m[0] <= new <= cfg.depth_m[1]:
                new = 2 * z - new  # the other way keeps inside the depth range
            new = float(np.clip(new, *cfg.depth_m))
            add("z", t, new - z, 1.0)
            z = new
    deg = np.deg2rad
    waves = {
        "yaw": _waves(rng, cfg.yaw_wave_rps, cfg.wave_period_s),
        "pitch": _waves(rng, deg(cfg.pitch_wave_deg), cfg.wave_period_s),
        "roll": _waves(rng, deg(cfg.roll_wave_deg), cfg.roll_period_s),
        "heave": _waves(rng, cfg.heave_wave_mps, cfg.heave_period_s),
    }
    heading = rng.uniform(0, 2 * np.pi)
    speed = _uniform(rng, cfg.current_mps)
    for axis, mean in (("current_n", speed * math.cos(heading)), ("current_e", speed * math.sin(heading))):
        waves[axis] = _waves(rng, cfg.current_drift_mps, cfg.current_period_s, n=2)
        start[axis] = mean
    offset = rng.uniform(-cfg.start_offset_m, cfg.start_offset_m, 2)
    return Plan(
        steps={k: tuple(np.asarray(c, dtype=float) for c in v) for k, v in steps.items()},
        start=start,
        yaw_rate_max_rps=_uniform(rng, cfg.yaw_rate_max_rps),
        pitch_max_rad=float(deg(_uniform(rng, cfg.pitch_max_deg))),
        roll_trim_rad=float(deg(_uniform(rng, cfg.roll_trim_deg))),
        waves=waves,
        start_ne_m=(float(offset[0]), float(offset[1])),
    )


def _smoothstep(s: np.ndarray) -> np.ndarray:
    """Return the quintic smoothstep of s clipped to [0, 1]: 0 to 1 with zero slope and curvature at both ends."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def command(plan: Plan, name: str, t: np.ndarray) -> np.ndarray:
    """Return the commanded u [m/s], psi [rad] or z [m] at times t: smooth steps, twice differentiable."""
    t0, delta, length = plan.steps[name]
    return plan.start[name] + _smoothstep((np.asarray(t)[:, None] - t0[None, :]) / length[None, :]) @ delta


def wave(plan: Plan, name: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return a disturbance (sum of sinusoids) and its time derivative at times t."""
    amp, omega, phase = plan.waves[name]
    arg = np.asarray(t)[:, None] * omega[None, :] + phase[None, :]
    return np.sin(arg) @ amp, np.cos(arg) @ (amp * omega)


def current(plan: Plan, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the NED sea current (n, 3) and its time derivative at times t; it is horizontal."""
    c, dc = np.zeros((len(t), 3)), np.zeros((len(t), 3))
    for axis, name in enumerate(("current_n", "current_e")):
        drift, rate = wave(plan, name, t)
        c[:, axis], dc[:, axis] = plan.start[name] + drift, rate
    return c, dc


# ---------------------------------------------------------------- dynamics


def _rhs(cfg: SimConfig, plan: Plan):
    """Return f(x, inputs) -> dx/dt of the vehicle and its autopilots, in plain floats for speed."""
    r_max, th_max, trim = plan.yaw_rate_max_rps, plan.pitch_max_rad, plan.roll_trim_rad
    tau_h, tau_r, tau_u, a_max = cfg.heading_tau_s, cfg.yaw_rate_tau_s, cfg.speed_tau_s, cfg.accel_max_mps2
    loss, band, wn, zeta = cfg.turn_speed_loss_s, cfg.depth_band_m, cfg.pitch_wn_rps, cfg.pitch_zeta
    k_roll, k_kick = cfg.roll_per_yaw_rate_s, cfg.roll_per_yaw_accel_s2
    wn_roll, zeta_roll = cfg.roll_wn_rps, cfg.roll_zeta
    l_r, l_q = cfg.sway_per_yaw_rate_m, cfg.heave_per_pitch_rate_m
    sin, cos, tanh = math.sin, math.cos, math.tanh

    def f(x, inputs):
        _, _, down, u, psi, psi_d, th, th_d, phi, phi_d = x
        u_cmd, psi_cmd, z_cmd, c_n, c_e, yaw_w, pitch_w, roll_w, heave_w = inputs
        psi_dd = (r_max * tanh((psi_cmd - psi) / (tau_h * r_max)) + yaw_w - psi_d) / tau_r
        u_d = a_max * tanh((u_cmd - u) / (tau_u * a_max)) - loss * u * psi_d * psi_d
        th_dd = wn * wn * (pitch_w - th_max * tanh((z_cmd - down) / band) - th) - 2 * zeta * wn * th_d
        phi_cmd = trim + k_roll * psi_d + k_kick * psi_dd + roll_w
        phi_dd = wn_roll * wn_roll * (phi_cmd - phi) - 2 * zeta_roll * wn_roll * phi_d
        sf, cf, st, ct, sp, cp = sin(phi), cos(phi), sin(th), cos(th), sin(psi), cos(psi)
        q = th_d * cf + psi_d * ct * sf  # body pitch and yaw rates
        r = -th_d * sf + psi_d * ct * cf
        v, w = -l_r * r, -l_q * q + heave_w  # sway and heave through the water
        vn = cp * ct * u + (cp * st * sf - sp * cf) * v + (cp * st * cf + sp * sf) * w + c_n
        ve = sp * ct * u + (sp * st * sf + cp * cf) * v + (sp * st * cf - cp * sf) * w + c_e
        vd = -st * u + ct * sf * v + ct * cf * w
        return (vn, ve, vd, u_d, psi_d, psi_dd, th_d, th_dd, phi_d, phi_dd)

    return f


def integrate(cfg: SimConfig, plan: Plan) -> Trajectory:
    """Return the vehicle state integrated with RK4 from a trimmed start over [0, duration_s]."""
    h = cfg.dt_s
    n = int(math.ceil(cfg.duration_s / h)) + 1
    t_half = np.arange(2 * n - 1) * (h / 2)  # nodes and midpoints
    c, _ = current(plan, t_half)
    inputs = np.column_stack(
        [
            command(plan, "u", t_half),
            command(plan, "psi", t_half),
            command(plan, "z", t_half),
            c[:, 0],
            c[:, 1],
            wave(plan, "yaw", t_half)[0],
            wave(plan, "pitch", t_half)[0],
            wave(plan, "roll", t_half)[0],
            wave(plan, "heave", t_half)[0],
        ]
    ).tolist()
    f = _rhs(cfg, plan)
    x = (*plan.start_ne_m, plan.start["z"], plan.start["u"], plan.start["psi"], 0.0, 0.0, 0.0, plan.roll_trim_rad, 0.0)
    xs, fs = [x], []
    for k in range(n - 1):
        a, m, b = inputs[2 * k], inputs[2 * k + 1], inputs[2 * k + 2]
        k1 = f(x, a)
        k2 = f([xi + h / 2 * ki for xi, ki in zip(x, k1)], m)
        k3 = f([xi + h / 2 * ki for xi, ki in zip(x, k2)], m)
        k4 = f([xi + h * ki for xi, ki in zip(x, k3)], b)
        fs.append(k1)
        x = tuple(xi + h / 6 * (p + 2 * q + 2 * r + s) for xi, p, q, r, s in zip(x, k1, k2, k3, k4))
        xs.append(x)
    fs.append(f(x, inputs[-1]))
    return Trajectory(t_s=np.arange(n) * h, x=np.array(xs), xdot=np.array(fs), plan=plan, cfg=cfg)


def hermite(traj: Trajectory, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the state (m, N_STATES) and its time derivative at times t (cubic Hermite between nodes)."""
    t = np.asarray(t, dtype=float)
    h = traj.t_s[1] - traj.t_s[0]
    k = np.clip(np.floor(t / h).astype(int), 0, len(traj.t_s) - 2)
    s = ((t - traj.t_s[k]) / h)[:, None]
    x0, x1, f0, f1 = traj.x[k], traj.x[k + 1], traj.xdot[k] * h, traj.xdot[k + 1] * h
    value = (
        (2 * s**3 - 3 * s**2 + 1) * x0 + (s**3 - 2 * s**2 + s) * f0 + (3 * s**2 - 2 * s**3) * x1 + (s**3 - s**2) * f1
    )
    rate = (
        (6 * s**2 - 6 * s) * x0 + (3 * s**2 - 4 * s + 1) * f0 + (6 * s - 6 * s**2) * x1 + (3 * s**2 - 2 * s) * f1
    ) / h
    return value, rate


# ---------------------------------------------------------------- kinematics


def kinematics(traj: Trajectory, t: np.ndarray) -> dict[str, np.ndarray]:
    """Return the true motion at times t: attitude, rates, velocities, specific force, position.

    Keys: euler (roll, pitch, yaw), w_nb_b (body rate over NED), w_ib_b (what a gyro measures),
    v_w_b (through the water), v_b (over ground, body), v_n (over ground, NED), f_b (specific
    force), ned_m (position from the start point), lat_lon_rad, each with one row per time.
    """
    cfg, plan = traj.cfg, traj.plan
    x, xd = hermite(traj, t)
    roll, pitch, yaw = x[:, 8], x[:, 6], x[:, 4]
    roll_d, pitch_d, yaw_d = x[:, 9], x[:, 7], x[:, 5]
    pitch_dd, yaw_dd = xd[:, 7], xd[:, 5]
    sf, cf, st, ct = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    p = roll_d - yaw_d * st
    q = pitch_d * cf + yaw_d * ct * sf
    r = -pitch_d * sf + yaw_d * ct * cf
    q_d = (
        pitch_dd * cf - pitch_d * sf * roll_d + yaw_dd * ct * sf - yaw_d * st * pitch_d * sf + yaw_d * ct * cf * roll_d
    )
    r_d = (
        -pitch_dd * sf - pitch_d * cf * roll_d + yaw_dd * ct * cf - yaw_d * st * pitch_d * cf - yaw_d * ct * sf * roll_d
    )
    w_nb = np.column_stack([p, q, r])
    l_r, l_q = cfg.sway_per_yaw_rate_m, cfg.heave_per_pitch_rate_m
    heave, heave_d = wave(plan, "heave", t)
    v_w = np.column_stack([x[:, 3], -l_r * r, -l_q * q + heave])
    v_w_d = np.column_stack([xd[:, 3], -l_r * r_d, -l_q * q_d + heave_d])
    R = rotation_nb(roll, pitch, yaw)
    c, c_d = current(plan, t)
    v_n = np.einsum("mij,mj->mi", R, v_w) + c
    a_n = np.einsum("mij,mj->mi", R, v_w_d + np.cross(w_nb, v_w)) + c_d

    lat0 = cfg.lat0_rad
    r_m, r_n = earth_radii_m(lat0)
    ned = x[:, :3]
    height = -ned[:, 2]
    lat = lat0 + ned[:, 0] / (r_m + height)
    lon = cfg.lon0_rad + ned[:, 1] / ((r_n + height) * math.cos(lat0))
    g_n = np.array([0.0, 0.0, gravity_mps2(lat0)])
    w_in = np.zeros_like(v_n)  # Earth and transport rates in NED
    if cfg.earth_rotation:
        w_ie = EARTH_RATE_RPS * np.column_stack([np.cos(lat), np.zeros_like(lat), -np.sin(lat)])
        w_en = np.column_stack(
            [v_n[:, 1] / (r_n + height), -v_n[:, 0] / (r_m + height), -v_n[:, 1] * np.tan(lat) / (r_n + height)]
        )
        w_in = w_ie + w_en
        a_n = a_n + np.cross(w_ie + w_in, v_n)  # (2 w_ie + w_en) x v_n

    def to_body(vec):
        return np.einsum("mji,mj->mi", R, vec)  # R^T vec

    return {
        "euler": np.column_stack([roll, pitch, yaw]),
        "w_nb_b": w_nb,
        "w_ib_b": w_nb + to_body(w_in),
        "v_w_b": v_w,
        "v_b": to_body(v_n),
        "v_n": v_n,
        "f_b": to_body(a_n - g_n),
        "ned_m": ned,
        "lat_lon_rad": np.column_stack([lat, lon]),
    }


def check_config(cfg: SimConfig) -> None:
    """Raise ConfigError naming the first simulate.* value that cannot make a mission."""
    if cfg.n_missions < 1:
        raise ConfigError(f"simulate.n_missions must be >= 1, got {cfg.n_missions}")
    if cfg.duration_s * cfg.dvl_rate_hz < 2:
        raise ConfigError(f"simulate.duration_s={cfg.duration_s} gives fewer than 2 DVL epochs")
    if not 0 < cfg.dt_s <= 0.2:
        raise ConfigError(f"simulate.dt_s must be in (0, 0.2] s, got {cfg.dt_s}")
    if not cfg.speed_levels_mps or min(cfg.speed_levels_mps) <= 0:
        raise ConfigError(f"simulate.speed_levels_mps must be positive speeds, got {cfg.speed_levels_mps}")
    if min(cfg.depth_m) <= 0:
        raise ConfigError(f"simulate.depth_m must lie below the surface (> 0), got {cfg.depth_m}")
