# Replay of the shipped demo bag with the random-weight test models (for tests and demos:
# the estimates mean nothing). `denkf replay bags/demo_30hz.mcap --params-file launch_configs/replay_test_models.yaml`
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
    model_dir: models/test-paper-sized
    ensemble_size: 32
    seed: 0
    sensor_timeout: 0.0
    intra_op_threads: 1
    virtual_force:
      p: 10.0
      position_scale: 1000.0
      contact_threshold: 3.0
    frames:
      base: base
      tip: tip
    publish_tf: true
