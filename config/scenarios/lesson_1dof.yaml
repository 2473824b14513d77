# The lesson's mini-lab as a live graph: 1-DOF joint (d = 0.5, b = 1), encoder sigma =
# 0.01 rad at 1 kHz, Luenberger observer L = [5 6], state feedback K = [3 2], x0 = [0.5 0].
/**/sim_joint:
  ros__parameters:
    joints: [joint1]
    model: damped_joint          # the lesson's joint q'' = -d q' + b u
    rate: 1000.0
    damping: [0.5]
    gain: [1.0]
    encoder_noise: [0.01]
    process_noise: [0.0]
    initial_position: [0.5]
    initial_velocity: [0.0]
    seed: 0
/**/observer:
  ros__parameters:
    joints: [joint1]
    model: damped_joint          # the lesson's joint q'' = -d q' + b u
    input_source: joint_states   # the torque the joint reports
    estimator: luenberger
    rate: 1000.0
    damping: [0.5]
    gain: [1.0]
    encoder_noise: [0.01]
    observer_gain: [5.0, 6.0]
    outlier_threshold: 0.0
/**/controller:
  ros__parameters:
    joints: [joint1]
    feedback_gain: [3.0, 2.0]
    damping: [0.5]
    gain: [1.0]
    effort_min: [-10.0]
    effort_max: [10.0]
    rate: 1000.0
