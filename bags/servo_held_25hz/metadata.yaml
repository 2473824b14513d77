rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    generator: scripts/make_robot_bags.py
    noise_above_quantization: ''
    seed: '25'
  duration:
    nanoseconds: 59966741662
  files:
  - duration:
      nanoseconds: 59966741662
    message_count: 3000
    path: servo_held_25hz.mcap
    starting_time:
      nanoseconds_since_epoch: 1767225600019290207
  message_count: 3000
  relative_file_paths:
  - servo_held_25hz.mcap
  ros_distro: jazzy
  starting_time:
    nanoseconds_since_epoch: 1767225600019290207
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 1500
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
  - message_count: 1500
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
