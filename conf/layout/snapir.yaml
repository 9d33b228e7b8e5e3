# The public Snapir logs' layout (../shared/data/snapir-akit), the simulator's, and the default: every key of
# stbeamsnet.data.layout.Layout. A new vehicle is one more file here, e.g. conf/layout/myauv.yaml, used by
#   dvc exp run -S layout=myauv -S data.raw_dir=/path/to/its/missions
# (README "Your own vehicle"). Columns a layout does not name are not read; the ingest stage names them.
name: snapir
format: csv               # csv: three files per mission folder; rosbag: one ROS1 .bag file or ROS2 bag folder per mission
mission: Trajectory{k}    # a mission's folder (or bag, .bag left out of its name); {k} is its number
time_unit: s              # of every time column (a bag's stamps are read in ns): s | ms | us | ns
imu:
  file: IMU_trajectory{k}.csv
  time: "Time [s]"
  acc: ["ACC X [m/s^2]", "ACC Y [m/s^2]", "ACC Z [m/s^2]"]   # specific force, body x y z (z down: -9.8 at rest)
  acc_unit: m/s^2         # m/s^2 | g | mg
  gyro: ["GYRO X [rad/s]", "GYRO Y [rad/s]", "GYRO Z [rad/s]"]
  gyro_unit: rad/s        # rad/s | deg/s
dvl:
  file: DVL_trajectory{k}.csv
  time: "Time [s]"
  velocity: ["DVL X [m/s]", "DVL Y [m/s]", "DVL Z [m/s]"]    # the vector in the DVL's axes
  beams: []               # or its four beam velocities (beam i at azimuth (i - 1) 90 + 45 deg): a least-squares vector
  unit: m/s               # of the vector or the beams: m/s | cm/s | mm/s
  beam_theta_deg: 20.0    # the beams' tilt from the vertical (the Snapir's WorkHorse: 20)
  rotation: []            # the DVL's rotation to the IMU's body frame (rows); []: not declared, the levelling's axes
                          # signs are chosen from the data (dataset.levelling.axes; the Snapir: [1, -1, 1])
gt:                       # the reference: geodetic position, NED velocity and attitude at ~the DVL's epochs
  file: GT_trajectory{k}.csv
  time: "Time [s]"
  position: ["Longitude [rad]", "Latitude [rad]", "Altitude [m]"]   # as labelled: the Snapir logs' "Longitude" is
                          # the latitude, which the navigate stage finds from the GT velocity
  position_unit: rad      # of the two angles: rad | deg
  velocity: ["V North [m/s]", "V East [m/s]", "V Down [m/s]"]
  velocity_unit: m/s
  attitude: ["Roll [rad]", "Pitch [rad]", "Yaw [rad]"]
  attitude_unit: rad      # rad | deg
bag:                      # format: rosbag (data/rosbag.py): the topics of one mission's bag
  imu: /imu/data          # sensor_msgs/msg/Imu
  dvl: /dvl/twist         # geometry_msgs/msg/TwistStamped or TwistWithCovarianceStamped, the DVL's axes
  gt: /gt/odometry        # nav_msgs/msg/Odometry: position (lon, lat, alt) [rad, rad, m], NED twist, attitude
  position: lon_lat_alt_rad   # what the odometry position holds (the only convention read so far)
  receive_time: false     # false: the messages' header stamps; true: when the bag recorded them
  t0_ns: 0                # subtracted from every stamp [ns]; null: the earliest stamp of the mission's three topics
  yaw_min_rad: 0.0        # yaw is wrapped into [yaw_min_rad, yaw_min_rad + 2 pi), [0, 2 pi) as the Snapir GT's
