"""What the launch files share: their true/false arguments and a node beside a robot's driver.

``launch/observer.launch.py`` and ``launch/velocity_filler.launch.py`` start one node of this
package on a robot: a params file (or none: the node's defaults), a namespace, its input
and output topics remapped, ``use_sim_time``. :func:`robot_node` builds that node from the
launch arguments (:func:`arguments` declares them); :func:`boolean` reads a true/false
argument (``demo.launch.py`` too).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from launch.actions import DeclareLaunchArgument
from launch.launch_context import LaunchContext
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'joint_observer'


def boolean(context: LaunchContext, name: str) -> bool:
    """The launch argument ``name`` as a bool; anything but true or false is refused."""
    value = LaunchConfiguration(name).perform(context).strip().lower()
    if value not in ('true', 'false'):
        msg = f'launch argument {name}:={value!r}: expected true or false'
        raise ValueError(msg)
    return value == 'true'


def robot_node(context: LaunchContext, executable: str, topics: Sequence[str],
               subtopics: Sequence[str] = ()) -> Node:
    """Node ``executable`` from the arguments ``params_file``, ``namespace``, ``use_sim_time``.

    Each of ``topics`` is a launch argument of the same name whose value the node's topic
    is remapped to; each of ``subtopics`` (``joint_states_estimated/covariance``) follows
    the remap of the topic it extends. An empty ``params_file`` passes none: the node's
    defaults (the model-free observer).
    """
    value = {t: LaunchConfiguration(t).perform(context).strip() for t in topics}
    for topic, target in value.items():
        if not target:
            msg = f"launch argument {topic}:='': give a topic name (default {topic})"
            raise ValueError(msg)
    remaps = [(t, value[t]) for t in topics]
    for sub in subtopics:
        base, _, tail = sub.partition('/')
        remaps.append((sub, f'{value[base]}/{tail}'))
    parameters: list[object] = []
    params_file = LaunchConfiguration('params_file').perform(context).strip()
    if params_file:
        parameters.append(params_file)
    parameters.append({'use_sim_time': boolean(context, 'use_sim_time')})
    return Node(package=PACKAGE, executable=executable, name=executable, output='screen',
                namespace=LaunchConfiguration('namespace').perform(context),
                parameters=parameters, remappings=remaps)


def arguments(sections: str, topics: Mapping[str, str]) -> list[DeclareLaunchArgument]:
    """The arguments :func:`robot_node` reads: the params file, namespace, ``topics``, sim time.

    ``sections``: what the params file holds, in words; ``topics``: each topic argument (its
    default the node's own name) and its description.
    """
    return [
        DeclareLaunchArgument('params_file', default_value='',
                              description=f'ROS 2 params YAML with {sections}; empty: the '
                                          "node's defaults"),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the nodes and their relative topics'),
        *(DeclareLaunchArgument(topic, default_value=topic, description=description)
          for topic, description in topics.items()),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='run on /clock (a bag played with its clock)'),
    ]
