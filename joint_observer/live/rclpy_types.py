"""rclpy's objects for what the package names as plain data: QoS profiles and message types.

rclpy is imported when a profile is built and a message class by its package's name, not
when this module is (the player and the launcher stay importable without a ROS install).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from joint_observer.core.errors import JointObserverError

if TYPE_CHECKING:
    from rclpy.qos import QoSProfile

    from joint_observer.qos import Profile


def qos_profile(profile: Profile) -> QoSProfile:
    """The rclpy QoSProfile of ``profile``; what it does not set is rclpy's default."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy[profile.history.upper()], depth=profile.depth,
                      reliability=ReliabilityPolicy[profile.reliability.upper()],
                      durability=DurabilityPolicy[profile.durability.upper()])


def message_type(msgtype: str, error: type[JointObserverError], use: str, remedy: str = ''
                 ) -> type:
    """The rclpy message class of ``pkg/msg/Name`` (or ``pkg/Name``), imported from ``pkg.msg``.

    Raises:
        error: the name is malformed, or the package is not installed; the message says the
            name, that it cannot ``use`` it, and the pip package (and ``remedy``, if given).

    """
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or parts[1] != 'msg' or not all(parts):
        msg = f'message type {msgtype!r} is malformed; expected pkg/msg/Name (std_msgs/msg/String)'
        raise error(msg)
    try:
        return getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])  # type: ignore[no-any-return]
    except (ImportError, AttributeError):
        msg = (f'message type {msgtype} is not installed in this Python, cannot {use} '
               f'(pip install ros-jazzy-{parts[0].replace("_", "-")}{remedy})')
        raise error(msg) from None
