# The Snapir missions as ROS bags, one per mission: Trajectory1.bag (ROS1) or a Trajectory1/ ROS2 bag folder
# (sqlite3 or mcap), the IMU as sensor_msgs/Imu, the DVL as a TwistStamped, the reference as nav_msgs/Odometry
# (data/rosbag.py). The CSV keys below are not read for bags; they stay the Snapir's.
defaults:
  - snapir
  - _self_
name: snapir_ros
format: rosbag
