"""The closed loop sim_joint -> observer -> controller, all three from one params file.

    ros2 launch joint_observer demo.launch.py [params_file:=FILE] [one_process:=false]
                                              [lockstep:=true]

``params_file`` defaults to the lesson's values, share/joint_observer/config/default.yaml
(config/kalman.yaml beside it swaps the Luenberger observer for a Kalman filter).

``one_process`` (default true): the three nodes in one process on one executor (the
``loop`` executable, as ``joint-observer demo`` runs them): a message between them stays
inside the process, and the loop takes less CPU than three processes (docs/BENCHMARKS.md).
``one_process:=false`` starts a process per node.

``lockstep:=true``: sim_joint takes sample k+1 only once the command answering sample k has
come, and publishes /clock; the observer and controller run on that clock with reliable
QoS (``joint_observer.live.launcher.LOCKSTEP_PARAMETERS``, the demo's ``--lockstep``).

Each node runs with OPENBLAS_NUM_THREADS=1 and OMP_NUM_THREADS=1 unless the environment
sets them (2x2 matrices: BLAS threads only contend with the node's own); the rest of the
environment, JOINT_OBSERVER_EXECUTOR included, is inherited.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.launch_context import LaunchContext
from launch.substitutions import (
    EnvironmentVariable,
    LaunchConfiguration,
    PathJoinSubstitution,
)
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from joint_observer.live.launch_args import PACKAGE, boolean
from joint_observer.live.launcher import NODES, write_lockstep_params
from launch import LaunchDescription

ONE_THREAD = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS')  # 1 unless the environment says


def _nodes(context: LaunchContext) -> list[Node]:
    params_file = LaunchConfiguration('params_file').perform(context)
    if boolean(context, 'lockstep'):  # the file with each node's lockstep values over it
        out = Path(tempfile.mkdtemp(prefix='joint_observer_lockstep_')) / 'params.yaml'
        params_file = str(write_lockstep_params(params_file, out))
    env = {name: EnvironmentVariable(name, default_value='1') for name in ONE_THREAD}
    if boolean(context, 'one_process'):
        return [Node(package=PACKAGE, executable='loop', output='screen',
                     parameters=[params_file], additional_env=env)]
    return [Node(package=PACKAGE, executable=name, name=name, output='screen',
                 parameters=[params_file], additional_env=env) for name in NODES]


def generate_launch_description() -> LaunchDescription:
    """Declare ``params_file``, ``one_process`` and ``lockstep``; start the nodes."""
    default = PathJoinSubstitution([FindPackageShare(PACKAGE), 'config', 'default.yaml'])
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default,
                              description='ROS 2 params YAML with sim_joint, observer and '
                                          'controller sections'),
        DeclareLaunchArgument('one_process', default_value='true',
                              description='the three nodes in one process on one executor'),
        DeclareLaunchArgument('lockstep', default_value='false',
                              description='sim_joint steps on the commands, on a /clock'),
        OpaqueFunction(function=_nodes),
    ])
