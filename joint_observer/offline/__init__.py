"""After a run, from its bag: no rclpy, no ROS graph.

- :mod:`~joint_observer.offline.replay`: a bag's encoder stream through the observer's own
  pipeline, and the estimates compared with the recorded ones.
- :mod:`~joint_observer.offline.figures`: the figures of a run (RMSE against truth, finite
  differences and theory, rates, drops).
- :mod:`~joint_observer.offline.plotting`: a run as a PNG.
- :mod:`~joint_observer.offline.verdict`: did the live loop close?
"""
