# A 7-joint arm, each joint with its own model and encoder, Kalman observer, poles placed
# per joint for the state feedback. The observer lists the joints in another order than
# the simulator: it matches them by name.
/**/sim_joint:
  ros__parameters:
    joints: [shoulder_pan, shoulder_lift, elbow, wrist_1, wrist_2, wrist_3, flange]
    model: damped_joint          # the lesson's joint q'' = -d q' + b u
    rate: 1000.0
    damping: [2.0, 2.5, 1.5, 1.0, 0.8, 0.6, 0.5]
    gain: [0.5, 0.4, 0.8, 2.0, 2.5, 3.0, 4.0]
    encoder_noise: [0.002, 0.002, 0.003, 0.005, 0.005, 0.008, 0.01]
    process_noise: [0.5, 0.5, 1.0, 2.0, 2.0, 4.0, 4.0]
    initial_position: [0.3, -0.4, 0.5, -0.2, 0.1, 0.6, -0.3]
    initial_velocity: [0.0]
    seed: 7
/**/observer:
  ros__parameters:
    joints: [flange, wrist_3, wrist_2, wrist_1, elbow, shoulder_lift, shoulder_pan]
    model: damped_joint          # the lesson's joint q'' = -d q' + b u
    input_source: joint_states   # the torque the joint reports
    estimator: kalman
    rate: 1000.0
    damping: [0.5, 0.6, 0.8, 1.0, 1.5, 2.5, 2.0]
    gain: [4.0, 3.0, 2.5, 2.0, 0.8, 0.4, 0.5]
    encoder_noise: [0.01, 0.008, 0.005, 0.005, 0.003, 0.002, 0.002]
    process_noise: [4.0, 4.0, 2.0, 2.0, 1.0, 0.5, 0.5]
    outlier_threshold: 0.0
/**/controller:
  ros__parameters:
    joints: [shoulder_pan, shoulder_lift, elbow, wrist_1, wrist_2, wrist_3, flange]
    damping: [2.0, 2.5, 1.5, 1.0, 0.8, 0.6, 0.5]
    gain: [0.5, 0.4, 0.8, 2.0, 2.5, 3.0, 4.0]
    feedback_poles: [-4.0, -5.0]
    effort_min: [-50.0]
    effort_max: [50.0]
    rate: 1000.0
