# The same plant and controller as config/default.yaml (the lesson's mini-lab: 1 kHz,
# sigma = 0.01 rad, d = 0.5, b = 1, K = [3 2]), with the velocity estimated by the
# steady-state Kalman filter instead of the Luenberger observer L = [5 6]. The filter
# assumes white acceleration noise of intensity q = process_noise on the joint and the
# encoder's sigma^2 as its measurement variance; its gain is the DARE's at each dt.
#
#   ros2 launch joint_observer demo.launch.py params_file:=<share>/config/kalman.yaml

/**/sim_joint:
  ros__parameters:
    joints: [joint1]
    model: damped_joint          # the lesson's joint q'' = -d q' + b u
    rate: 1000.0                 # Hz
    damping: [0.5]               # 1/s
    gain: [1.0]                  # rad/s^2 per N m
    discretization: euler
    encoder_noise: [0.01]        # rad
    counts_per_revolution: [0]
    process_noise: [0.0]
    initial_position: [0.5]      # rad
    initial_velocity: [0.0]      # rad/s
    seed: 0
    command_timeout: 0.1         # s
    publish_truth: true

/**/observer:
  ros__parameters:
    joints: [joint1]
    model: damped_joint          # the lesson's joint q'' = -d q' + b u
    estimator: kalman
    rate: 1000.0                 # Hz
    damping: [0.5]
    gain: [1.0]
    discretization: euler
    encoder_noise: [0.01]        # rad: R = sigma^2
    counts_per_revolution: [0]
    process_noise: [1.0]         # (rad/s^2)^2 s: Q of the filter
    kalman_steady_state: true
    initial_velocity_std: 1.0    # rad/s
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
