# The arm's default configuration: five IMUs (the paper's placement Z = [1, 5, 9, 14, 18]) and
# the pressure command, synchronised with message_filters' ApproximateTime.
# ROS 2 params-file format: `denkf run --params-file launch_configs/arm_default.yaml`.
# Every key is listed here with its default. Nested keys are parameters with dotted names, as
# ROS 2 flattens them: `ros2 param get /denkf schedule.rate_hz`, `-p schedule.rate_hz:=10.0`.
# The parameters are read at start-up (the node's parameter services answer, read-only).
denkf:
  ros__parameters:
    # --- Inputs ---------------------------------------------------------------------------
    inputs:
      # sensor_msgs/Imu topics in the order of the observation vector, and their mount
      # labels (1-4 on layer 1, ..., 17-20 on layer 5).
      imu_topics:
        - /arm/imu/mount_01
        - /arm/imu/mount_05
        - /arm/imu/mount_09
        - /arm/imu/mount_14
        - /arm/imu/mount_18
      imu_labels: [1, 5, 9, 14, 18]
      # header.frame_id of each IMU topic, same order; a message from another frame is
      # refused (counted in /diagnostics). Empty: not checked.
      imu_frames: []
      # tensegrity_denkf_msgs/PressureCommand, pressures in Pa, and how many each carries.
      pressure_topic: /arm/pressure/command
      pressure_count: 40
      # A MoCap pose topic (geometry_msgs/PoseStamped in the base frame) for live error
      # figures in /diagnostics and the end summary; it never feeds the filter. "": none.
      mocap_topic: ""
    # --- Synchronisation (message_filters) -----------------------------------------------
    sync:
      policy: approximate        # approximate (ApproximateTime) | exact (ExactTime)
      queue_size: 10             # messages kept per input
      max_interval: 0.01         # s, largest span of a set (ApproximateTime)
      age_penalty: 0.1           # ApproximateTime's age penalty
      inter_message_lower_bound: []   # s per input (IMUs, then pressure); empty: none
      # A tick with no complete set (messages lost on the way) is corrected with the
      # IMUs heard since the last observation, the others absent, when at least this
      # many are; 0: complete sets only (message_filters' behaviour).
      partial_min_imus: 3
    # --- Schedule ------------------------------------------------------------------------
    schedule:
      # Filter rate (Hz): the rate the filter steps at and the temporal embedding is told.
      rate_hz: 30.0
      # What steps the filter: `timer` (every 1 / rate_hz, with the newest set since the
      # last step) or `set` (as soon as a synchronised set completes; with no set for
      # sensor_timeout, predict-only steps every 1 / rate_hz until one comes). With `set`,
      # the sensors should publish at rate_hz: the models are told that rate.
      step_on: timer             # timer | set
      # s without a usable set before a predict-only step counts as a sensor timeout;
      # 0: 2 / rate_hz.
      sensor_timeout: 0.0
    # --- Input checks --------------------------------------------------------------------
    checks:
      # s a header stamp may go back before it counts as a time jump (a looped bag, a
      # restarted driver): the inputs and the filter restart instead of refusing every
      # message until the stamps catch up; smaller steps back are refused. 0: never.
      time_jump: 1.0
      # s a header stamp may be ahead of the message's arrival on the node's clock (the
      # bag's log time in replay); beyond, it is refused as a future stamp. 0: not checked.
      max_stamp_lead: 1.0
    # --- Filter --------------------------------------------------------------------------
    filter:
      # A directory with manifest.json and the ONNX files, or a rate-band set (bands.json:
      # a model directory per band of rate_hz, the node loading the band's). Relative paths
      # are taken from the params file's directory's parent (the repository root here), then
      # the cwd. models/denkf-pe-te-bands: a model per rate band, each trained on every
      # one-per-layer placement of the simulated arm but the held-out ones
      # (models/training/protocol.py), its sensor on a window fixed in time
      # (models/README.md); see models/ABLATION.md.
      model_dir: models/denkf-pe-te-bands
      # denkf (the filter), or a baseline on the same modules: dekf (extended Kalman
      # filter, Jacobians by central differences; ensemble_size >= 2S + 1), dpf (particle
      # filter, ensemble_size particles), sensor_only (the sensor model alone) or open_loop
      # (the transition model alone after the first set). Each takes the inflation its
      # model calibrated for it (manifest filter block); ~/ensemble carries the dEKF's
      # sigma points (their mean and covariance are the EKF's) and the DPF's particles.
      estimator: denkf
      ensemble_size: 32          # E, members (2..1024)
      seed: 0                    # initial draw and dropout masks
      inflation: 0.0             # per-second ensemble inflation (>= 1); 0: the model's calibrated one
      noise_scale: 0.0           # factor on the learned R (> 0); 0: 1, R as learned
      # Bounds of the per-dimension ensemble standard deviation after a step (model units:
      # the training data's std devs). Below min_spread the ensemble has collapsed, above
      # max_spread it diverges: either way it is dropped, counted, and the next set
      # re-initialises it.
      min_spread: 1.0e-9
      max_spread: 100.0
      intra_op_threads: 1        # ONNX Runtime threads per session (1..64)
    # --- Virtual force (contact) ---------------------------------------------------------
    virtual_force:
      p: 10.0                    # Minkowski exponent of delta (paper: 10)
      position_scale: 1000.0     # m -> mm before the norm
      contact_threshold: 0.0     # contact when contact_score exceeds this; 0: the model's calibrated one (per rate where it has them)
      contact_window: 0.0        # s, the contact score's smoothing window; 0: the model's
      # What the contact score measures the estimate against: free_motion (where the recent
      # pressure commands alone put the tip, the model's free-motion model; the innovation
      # for a model without one) or innovation (the update's normalised position innovation).
      contact_reference: free_motion
    # --- ROS 2 ---------------------------------------------------------------------------
    ros:
      frames:
        base: base               # header.frame_id of the pose, parent of the /tf transform
        tip: tip                 # child_frame_id of the transform
      publish_tf: true           # base -> tip on /tf
      # How the ~/reset and ~/set_pose services read requests: auto (per request:
      # rmw_fastrtps clients, ROS 2's default, and rmw_cyclonedds clients alike), or force
      # cyclone (rmw_cyclonedds' 16-byte header) or enhanced (rmw_fastrtps' DDS-RPC mapping).
      service_mapping: auto
    # Per-topic QoS as rclcpp spells its overrides, at the top level:
    # qos_overrides.<topic>.<publisher|subscription>.<reliability|durability|history|depth>,
    # the topic fully qualified (after remapping, or as named here). Not overridden: the IMUs
    # sensor-data QoS (best effort, keep last 5), everything else reliable, keep last 10.
    # For example:
    #   qos_overrides:
    #     /arm/imu/mount_01:
    #       subscription: {reliability: reliable, depth: 20}
    #     /denkf/pose:
    #       publisher: {durability: transient_local, depth: 1}
    qos_overrides: {}
