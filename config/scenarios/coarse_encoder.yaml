# A coarse 1024-count encoder (step 6.1 mrad) and no other noise: the Kalman filter takes
# R = step^2 / 12 from counts_per_revolution. Regulation from 0.5 rad.
/**/sim_joint:
  ros__parameters:
    joints: [joint1]
    model: damped_joint          # the lesson's joint q'' = -d q' + b u
    rate: 1000.0
    damping: [0.5]
    gain: [1.0]
    encoder_noise: [0.0]
    counts_per_revolution: [1024]
    process_noise: [1.0]
    initial_position: [0.5]
    seed: 13
/**/observer:
  ros__parameters:
    joints: [joint1]
    model: damped_joint          # the lesson's joint q'' = -d q' + b u
    input_source: joint_states   # the torque the joint reports
    estimator: kalman
    rate: 1000.0
    damping: [0.5]
    gain: [1.0]
    encoder_noise: [0.0]
    counts_per_revolution: [1024]
    process_noise: [1.0]
    outlier_threshold: 0.0
/**/controller:
  ros__parameters:
    joints: [joint1]
    damping: [0.5]
    gain: [1.0]
    feedback_gain: [3.0, 2.0]
    rate: 1000.0
