# The node with the shipped model (models/denkf-pe-te), to run beside the simulator (the robot
# the model was trained for, the placement Z = [1, 5, 9, 14, 18]). In a loopback-only
# namespace (scripts/loopback-netns bash -c '...'):
#   denkf run --params-file launch_configs/sim_demo.yaml &
#   denkf sim --publish --duration 60 --imu-locations 1,5,9,14,18
# Outputs: /denkf/pose, /denkf/ensemble, /denkf/virtual_force, /tf, /diagnostics (1 Hz).
denkf:
  ros__parameters:
    imu_topics:
      - /arm/imu/mount_01
      - /arm/imu/mount_05
      - /arm/imu/mount_09
      - /arm/imu/mount_14
      - /arm/imu/mount_18
    imu_labels: [1, 5, 9, 14, 18]
    pressure_topic: /arm/pressure/command
    pressure_count: 40
    rate_hz: 30.0
    sync:
      policy: approximate
      queue_size: 10
      max_interval: 0.01
      age_penalty: 0.1
      inter_message_lower_bound: []
      partial_min_imus: 3         # IMUs a partial observation needs; 0: complete sets only
    # Relative to this file's directory's parent (the repository root).
    model_dir: models/denkf-pe-te
    ensemble_size: 32
    seed: 0
    inflation: 0.0               # per-second ensemble inflation (>= 1); 0: the model's calibrated one
    noise_scale: 0.0             # factor on the learned R (> 0); 0: 1, R as learned
    sensor_timeout: 0.0
    intra_op_threads: 1
    virtual_force:
      p: 10.0
      position_scale: 1000.0
      contact_threshold: 0.0     # contact when contact_score exceeds this; 0: the model's calibrated threshold
      contact_window: 0.0        # s, the contact score's smoothing window; 0: the model's
    frames:
      base: base
      tip: tip
    publish_tf: true
