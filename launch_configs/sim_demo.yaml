# The node with the default models (models/denkf-pe-te-bands), to run beside the simulator (the
# robot the models were trained for, the placement Z = [1, 5, 9, 14, 18]). In a loopback-only
# namespace (scripts/loopback-netns bash -c '...'):
#   denkf run --params-file launch_configs/sim_demo.yaml &
#   denkf sim --publish --duration 60 --imu-locations 1,5,9,14,18
# Outputs: /denkf/pose, /denkf/ensemble, /denkf/virtual_force, /tf, /diagnostics (1 Hz).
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
      model_dir: models/denkf-pe-te-bands
      estimator: denkf
      ensemble_size: 32
      seed: 0
      inflation: 0.0             # 0: the model's calibrated one
      noise_scale: 0.0           # 0: R as learned
      intra_op_threads: 1
