rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    generator: scripts/make_robot_bags.py
    noise_above_quantization: front_left_wheel_joint,front_right_wheel_joint,rear_left_wheel_joint,rear_right_wheel_joint,ur_shoulder_pan_joint,ur_shoulder_lift_joint,ur_elbow_joint,ur_wrist_1_joint,ur_wrist_2_joint,ur_wrist_3_joint,robotiq_85_left_knuckle_joint,robotiq_85_right_knuckle_joint,robotiq_85_left_inner_knuckle_joint,robotiq_85_right_inner_knuckle_joint
    seed: '14'
  duration:
    nanoseconds: 82370993170
  files:
  - duration:
      nanoseconds: 82370993170
    message_count: 1600
    path: ros2_control_sim_10hz.mcap
    starting_time:
      nanoseconds_since_epoch: 1767225600053791145
  message_count: 1600
  relative_file_paths:
  - ros2_control_sim_10hz.mcap
  ros_distro: jazzy
  starting_time:
    nanoseconds_since_epoch: 1767225600053791145
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 800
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
  - message_count: 800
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
