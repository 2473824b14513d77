"""The observer beside a robot's driver (and, with ``controller:=true``, the controller).

    ros2 launch joint_observer observer.launch.py [params_file:=FILE] [namespace:=NS]
        [joint_states:=TOPIC] [joint_states_estimated:=TOPIC] [use_sim_time:=false]
        [controller:=false] [effort_commands:=TOPIC]

``params_file``: a ROS 2 params YAML with an ``observer`` section (``joint-observer tune -o``
writes one), and a ``controller`` section with ``controller:=true``; empty (the default):
the observer's defaults, model-free (white acceleration, Kalman filter).
``joint_states`` is the encoder stream the observer reads (ros2_control's
joint_state_broadcaster: ``/joint_states``), ``joint_states_estimated`` where it publishes
(its ``/covariance`` and ``/acceleration`` follow). Relative names resolve in ``namespace``.

``controller:=true`` also starts the controller on the estimates, its torques on
``effort_commands`` (a ros2_control effort forward-command controller:
``/effort_controller/commands``).
"""

from __future__ import annotations

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.launch_context import LaunchContext
from launch_ros.actions import Node

from joint_observer.live.launch_args import arguments, boolean, robot_node
from launch import LaunchDescription

ESTIMATES = 'joint_states_estimated'


def _nodes(context: LaunchContext) -> list[Node]:
    nodes = [robot_node(context, 'observer', ('joint_states', ESTIMATES),
                        (f'{ESTIMATES}/covariance', f'{ESTIMATES}/acceleration'))]
    if boolean(context, 'controller'):
        nodes.append(robot_node(context, 'controller', (ESTIMATES, 'effort_commands')))
    return nodes


def generate_launch_description() -> LaunchDescription:
    """Declare the arguments; start the observer (and the controller)."""
    return LaunchDescription([
        *arguments('an observer section (and a controller section)', {
            'joint_states': 'the encoder readings the observer subscribes '
                            '(sensor_msgs/JointState)',
            ESTIMATES: 'where the observer publishes its estimates',
            'effort_commands': "the controller's torques (std_msgs/Float64MultiArray), "
                               'e.g. /effort_controller/commands'}),
        DeclareLaunchArgument('controller', default_value='false',
                              description='also start the controller on the estimates'),
        OpaqueFunction(function=_nodes),
    ])
