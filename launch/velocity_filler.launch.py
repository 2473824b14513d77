"""The velocity filler beside a robot's driver: its joint_states again, with velocities.

    ros2 launch joint_observer velocity_filler.launch.py [params_file:=FILE] [namespace:=NS]
        [joint_states:=TOPIC] [joint_states_filled:=TOPIC] [use_sim_time:=false]

``params_file``: a ROS 2 params YAML with a ``velocity_filler`` section; empty (the
default): the filler's defaults. ``joint_states`` is the stream it reads (ros2_control's
joint_state_broadcaster: ``/joint_states``), ``joint_states_filled`` where it republishes
it; the two must differ. Relative names resolve in ``namespace``.
"""

from __future__ import annotations

from launch.actions import OpaqueFunction
from launch.launch_context import LaunchContext
from launch_ros.actions import Node

from joint_observer.live.launch_args import arguments, robot_node
from launch import LaunchDescription


def _nodes(context: LaunchContext) -> list[Node]:
    return [robot_node(context, 'velocity_filler', ('joint_states', 'joint_states_filled'))]


def generate_launch_description() -> LaunchDescription:
    """Declare the arguments; start the velocity filler."""
    return LaunchDescription([
        *arguments('a velocity_filler section', {
            'joint_states': 'the readings it subscribes (sensor_msgs/JointState)',
            'joint_states_filled': 'where it republishes them with velocities'}),
        OpaqueFunction(function=_nodes),
    ])
