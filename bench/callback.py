"""Callback: CPU per message of the observer's and the filler's callbacks in one process.

No executor and no transport: each node (``ObserverNode``, ``VelocityFillerNode``, built
in this process, its parameters the defaults with ``joints`` set for the observer) gets
serialized JointState messages (``--joints`` joints, position and effort, 1 ms apart, or
with ``--stamping clock`` stamped as a starved driver's clock stamps them: seeded draws, 70 %
back to back 5-64 us apart, the rest 0.5-4 ms, nearly every dt a new one) by a
direct call of its subscription callback, and publishes to a raw reader of another node of
this process (so a publish delivers, as beside a consumer). The relay is what bench/_ros.py's
relay does per message: ``deserialize_message`` (what rclpy's take does) and ``publish`` of
the message. Figure: process CPU time per message (``time.process_time``), the best of
``--blocks`` blocks of 1000 after 2000 messages of warm-up: the floor of each node's
callback, free of the executor and of the other processes. bench/beside.py measures the
same nodes as processes of their own.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from _common import figure, header, parser, private_ros_graph

from joint_observer.core.units import NS_PER_S

BLOCK, WARMUP = 1000, 2000


def stamps(count: int, stamping: str) -> list[int]:
    """``count`` stamps (ns): 1 ms apart (grid), or a starved driver's clock (see the module)."""
    if stamping == 'grid':
        return [NS_PER_S + k * 1_000_000 for k in range(count)]
    rng = np.random.default_rng(22)
    dts = np.where(rng.random(count) < 0.7, rng.integers(5_000, 64_000, count),
                   rng.integers(500_000, 4_000_000, count))
    return [int(t) for t in NS_PER_S + np.cumsum(dts)]


def messages(joints: int, count: int, stamping: str = 'grid') -> list[bytes]:
    """``count`` serialized JointStates of ``joints`` joints, stamped by :func:`stamps`."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    names = [f'joint{i + 1}' for i in range(joints)]
    out = []
    for k, t in enumerate(stamps(count, stamping)):
        msg = JointState(name=names, position=[0.1 * i + 1e-3 * k for i in range(joints)],
                         effort=[0.0] * joints)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, NS_PER_S)
        out.append(serialize_message(msg))
    return out


def cost(callback: Callable[[bytes], None], data: list[bytes], blocks: int) -> float:
    """Best CPU time per message (us) over ``blocks`` blocks, after the warm-up."""
    for raw in data[:WARMUP]:
        callback(raw)
    best = float('inf')
    for b in range(blocks):
        block = data[WARMUP + b * BLOCK:WARMUP + (b + 1) * BLOCK]
        t0 = time.process_time()
        for raw in block:
            callback(raw)
        best = min(best, (time.process_time() - t0) / len(block) * 1e6)
    return best


def measure(system: str, joints: int, blocks: int, stamping: str = 'grid') -> float:
    """The cost per message of one system, in a fresh rclpy context."""
    import rclpy
    from rclpy.node import Node
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    names = ','.join(f'joint{i + 1}' for i in range(joints))
    args = ['callback', '--ros-args', '-p', f'joints:=[{names}]'] if system == 'observer' else []
    rclpy.init(args=args)
    try:
        sink = Node('bench_callback_sink')
        for topic in ('joint_states_relayed', 'joint_states_estimated', 'joint_states_filled'):
            sink.create_subscription(JointState, topic, lambda _m: None, 10, raw=True)
        callback: Callable[[bytes], None]
        if system == 'relay':
            node = Node('relay')
            out = node.create_publisher(JointState, 'joint_states_relayed', 10)

            def callback(raw: bytes) -> None:
                out.publish(deserialize_message(raw, JointState))
        elif system == 'observer':
            from joint_observer.nodes.observer import ObserverNode

            node = ObserverNode()
            callback = node._on_joint_state  # noqa: SLF001 - the subscription's callback
        else:
            from joint_observer.nodes.velocity_filler import VelocityFillerNode

            node = VelocityFillerNode()
            callback = node._on_joint_state  # noqa: SLF001
        time.sleep(0.5)  # the sink's readers matched
        return cost(callback, messages(joints, WARMUP + blocks * BLOCK, stamping), blocks)
    finally:
        rclpy.shutdown()


def main() -> None:
    """Each system's callback cost per message, per joint count, and node / relay."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--joints', nargs='+', type=int, default=[7, 14])
    p.add_argument('--blocks', type=int, help='blocks of 1000 (default 10, quick 1)')
    p.add_argument('--stamping', choices=['grid', 'clock'], default='grid',
                   help="1 ms apart (default), or a starved driver's clock: a new dt each")
    args = p.parse_args()
    blocks = args.blocks or (1 if args.quick else 10)
    private_ros_graph()
    header('callback: CPU per message of the node callbacks in one process')
    for joints in args.joints:
        us = {s: measure(s, joints, blocks, args.stamping)
              for s in ('relay', 'observer', 'filler')}
        for system, value in us.items():
            figure(f'{joints} joints {system} callback', value, 'us',
                   f'best of {blocks} blocks of {BLOCK}, {args.stamping} stamps')
        for system in ('observer', 'filler'):
            figure(f'{joints} joints {system} / relay', us[system] / us['relay'])


if __name__ == '__main__':
    main()
