denkf:
  ros__parameters:
    inputs:
      imu_topics: [/a, /b]
      imu_labels: [1, 2]
      pressure_topic: /p
