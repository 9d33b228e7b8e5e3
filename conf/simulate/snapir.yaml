# The simulator (the embedded default data): every field of stbeamsnet.data.simulate.SimConfig, whose
# docstrings say what each does. The defaults are calibrated to the nine real Snapir logs
# (python -m pipeline.calibrate); a profile may change any of them.
n_missions: 9
duration_s: 400.0
imu_rate_hz: 100.0
dvl_rate_hz: 1.0                          # GT is written at the DVL epochs, as in the real logs
dt_s: 0.05                                # RK4 step; the fastest dynamics: 0.5 s yaw lag, 2.5 rad/s roll
# Mission plan. Each mission draws its own style (leg length, event odds) from these ranges.
leg_s: [15.0, 100.0]                      # mean leg length of a mission
speed_levels_mps: [1.5, 2.0, 2.3, 2.6]    # the plateaus of the real logs
p_speed_change: [0.15, 0.75]
p_turn: [0.3, 1.0]
turn_deg: [30.0, 200.0]                   # heading change of one turn, either side
arc_rate_rps: 0.03                        # legs are gentle arcs of up to this yaw rate
p_depth_change: [0.0, 0.4]
depth_change_m: [2.0, 15.0]               # size of one depth change, either way
depth_m: [4.0, 35.0]                      # the depths a mission keeps to
# Autopilots and vehicle response.
yaw_rate_max_rps: [0.2, 0.33]             # per mission; turn peaks of the real logs
heading_tau_s: 4.0                        # heading error -> yaw-rate command
yaw_rate_tau_s: 0.5                       # yaw-rate lag behind its command
speed_tau_s: 5.0
accel_max_mps2: 0.15
turn_speed_loss_s: 2.0                    # du/dt loses this * u * psi_dot^2 in a turn (drag)
pitch_max_deg: [10.0, 20.0]               # per mission; dives and climbs of the real logs
depth_band_m: 3.0                         # depth error at which the pitch command nears its limit
pitch_wn_rps: 1.0
pitch_zeta: 0.8
roll_trim_deg: [-2.0, 0.5]
roll_per_yaw_rate_s: 0.22                 # roll into a turn [rad per rad/s]
roll_per_yaw_accel_s2: -0.3               # the rudder's roll kick at a turn's start [rad per rad/s^2]
roll_wn_rps: 2.5                          # the lightly damped roll mode a turn sets ringing
roll_zeta: 0.15
sway_per_yaw_rate_m: 3.4                  # L_r: sway through the water v = -L_r r
heave_per_pitch_rate_m: 2.4               # L_q: heave through the water w = -L_q q
# Disturbances: smooth random sums of sinusoids, and the sea current.
wave_period_s: [6.0, 40.0]
yaw_wave_rps: 0.004                       # std added to the yaw-rate command
pitch_wave_deg: 0.3                       # std added to the pitch command
roll_wave_deg: 1.0                        # slow roll wander: the real ACC Y drifts by ~0.2 m/s^2
roll_period_s: [30.0, 200.0]
heave_wave_mps: 0.025                     # std of a heave through the water (DVL Z ripple)
heave_period_s: [4.0, 8.0]
current_mps: [0.1, 0.4]                   # mean horizontal current, any direction
current_drift_mps: 0.03                   # std of its slow change over the mission
current_period_s: [300.0, 1500.0]
# Where on Earth (off Haifa, as the real logs): gravity, Earth rate, geodetic GT.
lat0_rad: 0.60898
lon0_rad: 0.57334
start_offset_m: 500.0                     # each mission starts up to this far from (lat0, lon0)
earth_rotation: true                      # Earth rate in the gyro, Coriolis in the accelerometer
# Phins-like IMU errors: biases and scale factors per mission, noise per sample.
acc_bias_mps2: 0.0005
gyro_bias_rps: 5.0e-8
acc_scale_factor: 0.0001
gyro_scale_factor: 1.0e-5
acc_noise_mps2: [0.015, 0.022, 0.018]     # std at noise_speed_mps
gyro_noise_rps: [0.0006, 0.00033, 0.00026]
noise_speed_mps: 2.0                      # vibration noise scales with (u / noise_speed_mps)^2
imu_decimals: 4                           # the exported IMU files keep 4 decimals
dvl_noise_mps: [0.005, 0.007, 0.007]
