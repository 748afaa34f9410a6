# The shipped DEnKF-PE model (models/denkf-pe): positional embedding of the IMU labels, no
# temporal embedding; trained on every one-per-layer placement but the held-out ones, at 30 Hz
# only, so keep schedule.rate_hz at 30. `denkf run --params-file launch_configs/denkf_pe.yaml`
# Every other key keeps its default: launch_configs/arm_default.yaml lists and explains them.
denkf:
  ros__parameters:
    inputs:
      imu_topics:
        - /arm/imu/mount_01
        - /arm/imu/mount_05
        - /arm/imu/mount_09
        - /arm/imu/mount_14
        - /arm/imu/mount_18
      imu_labels: [1, 5, 9, 14, 18]
      pressure_topic: /arm/pressure/command
      pressure_count: 40
    sync:
      policy: approximate
      queue_size: 10
      max_interval: 0.01
      age_penalty: 0.1
      inter_message_lower_bound: []
      partial_min_imus: 3
    schedule:
      rate_hz: 30.0
      step_on: timer
      sensor_timeout: 0.0
    filter:
      # Relative to this file's directory's parent (the repository root).
      model_dir: models/denkf-pe
      estimator: denkf
      ensemble_size: 32
      seed: 0
      inflation: 0.0             # 0: the model's calibrated one
      noise_scale: 0.0           # 0: R as learned
      intra_op_threads: 1
