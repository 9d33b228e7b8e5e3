# A worked example of a vehicle's own layout (README "Your own vehicle"): mission folders dive_1, dive_2, ...,
# each with imu_K.csv, dvl_K.csv and ins_K.csv; times in ms, the accelerometer in g, the gyro in deg/s, the DVL in
# mm/s, the INS velocity in cm/s and its angles in degrees. Ingest converts them to the canonical table, so
#   dvc exp run -S layout=myauv -S data.raw_dir=/path/to/dives -S 'split.test_missions=[dive_1,dive_2]' -S tune.fold=dive_1
# runs the whole experiment on them. tests/data/test_layout.py ingests a real Snapir mission written this way.
name: myauv
format: csv
mission: dive_{k}
time_unit: ms
imu:
  file: imu_{k}.csv
  time: stamp
  acc: [fx, fy, fz]
  acc_unit: g
  gyro: [wx, wy, wz]
  gyro_unit: deg/s
dvl:
  file: dvl_{k}.csv
  time: stamp
  velocity: [u, v, w]
  beams: []               # or [b1, b2, b3, b4]: the four beam velocities, solved by least squares
  unit: mm/s
  beam_theta_deg: 20.0
  rotation: []            # e.g. [[0.7071, -0.7071, 0], [0.7071, 0.7071, 0], [0, 0, 1]]: a DVL turned 45 deg about z
gt:
  file: ins_{k}.csv
  time: stamp
  position: [lon, lat, alt]
  position_unit: deg
  velocity: [vn, ve, vd]
  velocity_unit: cm/s
  attitude: [roll, pitch, yaw]
  attitude_unit: deg
bag:
  imu: /imu/data
  dvl: /dvl/twist
  gt: /gt/odometry
  position: lon_lat_alt_rad
  receive_time: false
  t0_ns: 0
  yaw_min_rad: 0.0
