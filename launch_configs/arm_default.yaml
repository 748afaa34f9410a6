# The arm's default configuration: five IMUs (the paper's placement Z = [1, 5, 9, 14, 18]) and
# the pressure command, synchronised with message_filters' ApproximateTime.
# ROS 2 params-file format: `denkf run --params-file launch_configs/arm_default.yaml`.
denkf:
  ros__parameters:
    # sensor_msgs/Imu topics in the order of the observation vector, and their mount labels.
    imu_topics:
      - /arm/imu/mount_01
      - /arm/imu/mount_05
      - /arm/imu/mount_09
      - /arm/imu/mount_14
      - /arm/imu/mount_18
    imu_labels: [1, 5, 9, 14, 18]
    # tensegrity_denkf_msgs/PressureCommand, pressures in Pa.
    pressure_topic: /arm/pressure/command
    pressure_count: 40
    # Filter rate (Hz): the rate the temporal embedding is told.
    rate_hz: 30.0
    sync:
      policy: approximate        # approximate | exact
      queue_size: 10             # messages kept per input
      max_interval: 0.01         # s, largest span of a set
      age_penalty: 0.1
      inter_message_lower_bound: []   # s per input (IMUs, then pressure); empty: none
