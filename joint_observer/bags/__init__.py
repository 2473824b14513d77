"""Read and write rosbag2 bags with rosbags and mcap: no rclpy, no ROS message packages.

- :func:`read_messages` streams any rosbag2 (MCAP or sqlite3 storage, detected from
  metadata.yaml) or bare .mcap/.db3 file in log-time order; strict, raises BagError on damage.
- :func:`read_messages_tolerant` returns ``(list[BagMessage], ReadReport)``: every complete
  message of a truncated or corrupt MCAP, and a report of how far the file went.
- :func:`bag_topics`, :func:`listed_topics`, :func:`find_topic`, :func:`bag_info`,
  :func:`format_info` describe a bag.
- :func:`open_bag` resolves a bag once for a command that reads it more than once.
- :class:`BagWriter` writes rosbag2 MCAP (or sqlite3), metadata version 9, for Jazzy.

Messages are rosbags dataclasses from :data:`TYPESTORE` (ROS 2 Jazzy), see :func:`msg_class`.
"""

from __future__ import annotations

from joint_observer.bags.bag_writer import (
    METADATA_VERSION,
    QOS_PRESETS,
    RELIABLE_QOS,
    SENSOR_DATA_QOS,
    BagWriter,
    refuse_existing,
)
from joint_observer.bags.discovery import bag_topics, find_topic, listed_topics, readable_topics
from joint_observer.bags.info import BagInfo, bag_info, format_info
from joint_observer.bags.message_reader import BagMessage, read_messages
from joint_observer.bags.source import BagSource, DamagedBagError, open_bag
from joint_observer.bags.tolerant import ReadReport, read_messages_tolerant
from joint_observer.bags.topics import TopicInfo
from joint_observer.bags.types import TYPESTORE, msg_class

__all__ = [
    'METADATA_VERSION',
    'QOS_PRESETS',
    'RELIABLE_QOS',
    'SENSOR_DATA_QOS',
    'TYPESTORE',
    'BagInfo',
    'BagMessage',
    'BagSource',
    'BagWriter',
    'DamagedBagError',
    'ReadReport',
    'TopicInfo',
    'bag_info',
    'bag_topics',
    'find_topic',
    'format_info',
    'listed_topics',
    'msg_class',
    'open_bag',
    'read_messages',
    'read_messages_tolerant',
    'readable_topics',
    'refuse_existing',
]
