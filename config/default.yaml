# The lesson's mini-lab ("Why Estimation Matters for Feedback", section 6.1) as three nodes:
# a 1-DOF joint q'' = -d q' + b u with d = 0.5 1/s, b = 1 rad/s^2 per N m, sampled at
# 1 kHz by an encoder with sigma = 0.01 rad, its velocity estimated by the Luenberger
# observer L = [5 6], regulated to q = 0 by u = -K x_hat with K = [3 2], from q = 0.5 rad.
# Both the plant and the observer are discretized by forward Euler, as in the lesson.
#
# Double parameters are written with a decimal point (1000.0, not 1000): ROS refuses an
# integer for a double parameter.
#
#   ros2 launch joint_observer demo.launch.py
#   sim_joint --ros-args --params-file config/default.yaml   (and observer, controller)

/**/sim_joint:
  ros__parameters:
    joints: [joint1]
    model: damped_joint          # the lesson's joint q'' = -d q' + b u
    rate: 1000.0                 # Hz
    damping: [0.5]               # 1/s
    gain: [1.0]                  # rad/s^2 per N m
    discretization: euler
    encoder_noise: [0.01]        # rad
    counts_per_revolution: [0]   # unquantized, as in the lesson
    process_noise: [0.0]         # the lesson's plant has no disturbance
    initial_position: [0.5]      # rad
    initial_velocity: [0.0]      # rad/s
    seed: 0
    command_timeout: 0.1         # s
    publish_truth: true

/**/observer:
  ros__parameters:
    joints: [joint1]
    model: damped_joint          # the lesson's joint q'' = -d q' + b u
    estimator: luenberger
    rate: 1000.0                 # Hz
    damping: [0.5]
    gain: [1.0]
    discretization: euler
    encoder_noise: [0.01]
    counts_per_revolution: [0]
    process_noise: [1.0]         # (rad/s^2)^2 s, used by the kalman estimator only
    observer_gain: [5.0, 6.0]    # L = [l1, l2]: 1/s, 1/s^2
    initial_estimate: [0.0, 0.0] # x_hat0 = 0 at the first sample, as the lesson's lab
    input_source: joint_states
    timeout: 0.1                 # s
    diagnostics_period: 1.0      # s
    outlier_threshold: 0.0       # the outlier gate off: every reading is fused

/**/controller:
  ros__parameters:
    joints: [joint1]
    feedback_gain: [3.0, 2.0]    # K = [k1, k2]: N m/rad, N m s/rad
    damping: [0.5]
    gain: [1.0]
    effort_min: [-10.0]          # N m
    effort_max: [10.0]           # N m
    rate: 1000.0                 # Hz
    estimate_timeout: 0.05       # s
    reference: constant
    reference_offset: [0.0]      # rad
    feedforward: false
