denkf:
  ros__parameters:
    imu_topics: [/a, /b]
    imu_labels: [1, 2]
    pressure_topic: /p
