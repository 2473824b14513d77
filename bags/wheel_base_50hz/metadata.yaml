rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    generator: scripts/make_robot_bags.py
    noise_above_quantization: ''
    seed: '2'
  duration:
    nanoseconds: 59986703089
  files:
  - duration:
      nanoseconds: 59986703089
    message_count: 6000
    path: wheel_base_50hz.mcap
    starting_time:
      nanoseconds_since_epoch: 1767225600008731086
  message_count: 6000
  relative_file_paths:
  - wheel_base_50hz.mcap
  ros_distro: jazzy
  starting_time:
    nanoseconds_since_epoch: 1767225600008731086
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 3000
    topic_metadata:
      name: /joint_states
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 3000
    topic_metadata:
      name: /joint_states_true
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  version: 9
