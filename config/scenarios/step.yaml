# Tracking a 0.5 rad step at t = 1 s with a Kalman observer and K placed at -6, -8.
/**/sim_joint:
  ros__parameters:
    joints: [joint1]
    model: damped_joint          # the lesson's joint q'' = -d q' + b u
    rate: 1000.0
    damping: [0.5]
    gain: [1.0]
    encoder_noise: [0.005]
    process_noise: [1.0]
    initial_position: [0.0]
    seed: 11
/**/observer:
  ros__parameters:
    joints: [joint1]
    model: damped_joint          # the lesson's joint q'' = -d q' + b u
    input_source: joint_states   # the torque the joint reports
    estimator: kalman
    rate: 1000.0
    damping: [0.5]
    gain: [1.0]
    encoder_noise: [0.005]
    process_noise: [1.0]
    outlier_threshold: 0.0
/**/controller:
  ros__parameters:
    joints: [joint1]
    damping: [0.5]
    gain: [1.0]
    feedback_poles: [-6.0, -8.0]
    effort_min: [-30.0]
    effort_max: [30.0]
    rate: 1000.0
    reference: step
    reference_offset: [0.0]
    reference_amplitude: [0.5]
    reference_step_time: 1.0
