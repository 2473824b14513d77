# Tracking a 0.3 rad, 1 Hz sine with model feedforward u_ff = (q_ref'' + d q_ref') / b,
# Kalman observer, K placed at -10, -12.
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
    seed: 12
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
    feedback_poles: [-10.0, -12.0]
    effort_min: [-30.0]
    effort_max: [30.0]
    rate: 1000.0
    reference: sine
    reference_offset: [0.0]
    reference_amplitude: [0.3]
    reference_frequency: 1.0
    feedforward: true
