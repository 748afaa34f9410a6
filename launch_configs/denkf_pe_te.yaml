# The shipped DEnKF-PE+TE model (models/denkf-pe-te): positional embedding of the IMU labels and
# the continuous temporal embedding of the rate, trained on every one-per-layer placement of the
# simulated arm but the held-out ones, at 5-50 Hz (models/training/protocol.py). Any one-per-layer
# placement of mounts 1..20 (an IMU may be missing) and any rate in 5-50 Hz.
# `denkf run --params-file launch_configs/denkf_pe_te.yaml`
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
      partial_min_imus: 3         # IMUs a partial observation needs; 0: complete sets only
    # Models: a directory with manifest.json and the four ONNX files. Relative paths are taken
    # from the params file's directory's parent (the repository root here), then the cwd.
    model_dir: models/denkf-pe-te
    ensemble_size: 32            # E, members
    seed: 0                      # initial draw and dropout masks
    inflation: 0.0               # per-second ensemble inflation (>= 1); 0: the model's calibrated one
    noise_scale: 0.0             # factor on the learned R (> 0); 0: 1, R as learned
    sensor_timeout: 0.0          # s without a usable set before predict-only is a timeout; 0: 2 / rate_hz
    intra_op_threads: 1          # ONNX Runtime threads per session
    virtual_force:
      p: 10.0                    # Minkowski exponent (paper: 10)
      position_scale: 1000.0     # m -> mm before the norm
      contact_threshold: 0.0     # contact when contact_score exceeds this; 0: the model's calibrated threshold
      contact_window: 0.0        # s, the contact score's smoothing window; 0: the model's
    frames:
      base: base
      tip: tip
    publish_tf: true             # base -> tip on /tf
    # The estimator: denkf (the filter), or a baseline for comparisons on the same modules:
    # dekf (extended Kalman filter, Jacobians by central differences; ensemble_size >= 2S + 1),
    # dpf (particle filter, ensemble_size particles), sensor_only (the sensor model alone) or
    # open_loop (the transition model alone after the first set). Each takes the inflation its
    # model calibrated for it (manifest filter block); ~/ensemble carries the dEKF's sigma points
    # (their mean and covariance are the EKF's) and the DPF's resampled particles.
    estimator: denkf
