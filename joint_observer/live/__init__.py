"""On a live ROS graph: record, play, launch the nodes as processes, bound a teardown.

- :mod:`~joint_observer.live.recorder`: topics into a rosbag2 bag, raw CDR as received.
- :mod:`~joint_observer.live.player`: a bag republished at its recorded times, with /clock.
- :mod:`~joint_observer.live.launcher`: the nodes as processes on a private ROS domain.
- :mod:`~joint_observer.live.flow_clock`: a /clock that waits for the graph to keep up.
- :mod:`~joint_observer.live.teardown`: a time limit on a ROS process's teardown.

These need rclpy (the launcher and the teardown excepted); the offline analysis of what
they record is :mod:`joint_observer.offline`.
"""
