# The faults a real encoder stream has: a 0.3 s drop-out at 1 s (longer than the
# observer's 0.1 s timeout: it resets), a NaN sample at 1.6 s, a duplicated stamp at
# 1.8 s, an out-of-order stamp at 2.0 s and a 5 s jump forward in time at 2.4 s.
/**/sim_joint:
  ros__parameters:
    joints: [joint1]
    model: damped_joint          # the lesson's joint q'' = -d q' + b u
    rate: 1000.0
    damping: [0.5]
    gain: [1.0]
    encoder_noise: [0.01]
    process_noise: [1.0]
    initial_position: [0.5]
    seed: 14
    faults: ['dropout@1.0+0.3', 'nan@1.6', 'duplicate@1.8', 'reorder@2.0', 'jump@2.4+5.0']
/**/observer:
  ros__parameters:
    joints: [joint1]
    model: damped_joint          # the lesson's joint q'' = -d q' + b u
    input_source: joint_states   # the torque the joint reports
    estimator: kalman
    rate: 1000.0
    damping: [0.5]
    gain: [1.0]
    encoder_noise: [0.01]
    process_noise: [1.0]
    max_future: 10.0
    outlier_threshold: 0.0
/**/controller:
  ros__parameters:
    joints: [joint1]
    damping: [0.5]
    gain: [1.0]
    feedback_gain: [3.0, 2.0]
    rate: 1000.0
    estimate_timeout: 0.05
