"""Bulk I/O of rosbag2 MCAP bags: whole topics as arrays, millions of messages per second.

- :func:`read_joint_state_arrays`: every message of a JointState topic as arrays
  (:class:`JointStateArrays`), in the order and with the bits of
  :func:`joint_observer.bags.read_messages_tolerant`; :func:`read_raw_messages`: those of
  any topic as their log times and CDR bytes.
- :func:`encode_joint_states`: the CDR of many JointStates with the same names, one buffer.
- :func:`write_raw_bag` and :class:`BulkBagWriter`: a rosbag2 MCAP bag from per-topic CDR
  buffers, as :class:`joint_observer.bags.BagWriter` writes it.
"""

from __future__ import annotations

from joint_observer.bags.bulk.array_reader import (
    JointStateArrays,
    read_joint_state_arrays,
    read_raw_messages,
)
from joint_observer.bags.bulk.batch_writer import BulkBagWriter, RawMessages, write_raw_bag
from joint_observer.bags.bulk.encode import encode_joint_states, encode_joint_trajectory_points

__all__ = [
    'BulkBagWriter',
    'JointStateArrays',
    'RawMessages',
    'encode_joint_states',
    'encode_joint_trajectory_points',
    'read_joint_state_arrays',
    'read_raw_messages',
    'write_raw_bag',
]
