"""Filler: CPU per message of the velocity filler against the observer's, in the same process.

For 6 and 14 joints at 500 Hz and 1 kHz (stamps on the rate's grid, positions on sines with
encoder noise), the observer node (kalman, white acceleration: its defaults) and the
velocity filler node are built in this process on a private ROS graph and fed the same
serialized JointState messages through their subscription callbacks (``_on_joint_state``,
what the executor calls with the taken bytes), in alternating blocks; each publishes for
real (the middleware's write included). The executor's take is the same for both (raw
subscriptions) and is left out. CPU is the process's (user + system, all threads: the
kernel's process CPU clock), per message, the best block of ``--blocks``: the machine is
shared.

A third system, ``filler via rclpy messages``, is the filler's core with rclpy's own
message conversions (deserialize_message, set velocity, publish the message): what decoding
the CDR bytes and re-encoding only the velocity saves.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from _common import figure, header, parser, private_ros_graph

from joint_observer.cdr import JointStateEncoder

if TYPE_CHECKING:
    from rclpy.node import Node

BLOCK = 500  # messages per timed block


def messages(n: int, rate: float, count: int, seed: int = 0) -> list[bytes]:
    """``count`` JointState messages of ``n`` joints at ``rate`` Hz, stamps from now."""
    rng = np.random.default_rng(seed)
    names = [f'joint_{i}' for i in range(n)]
    encoder = JointStateEncoder(names, fields=('position',))
    omega = rng.uniform(0.5, 3.0, n)
    t0 = time.time_ns() - round(count * 1e9 / rate)  # never ahead of the nodes' clock
    out = []
    for k in range(count):
        t = t0 + round(k * 1e9 / rate)
        q = 0.5 * np.sin(omega * k / rate) + rng.normal(0.0, 1e-3, n)
        out.append(encoder.encode(*divmod(t, 10 ** 9), position=q))
    return out


def systems(n: int, rate: float, context: object
            ) -> tuple[dict[str, Callable[[bytes], None]], tuple[Node, ...]]:
    """The systems under test (name -> callback taking the serialized bytes), and their nodes."""
    from rclpy.parameter import Parameter
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from joint_observer.nodes.observer import ObserverNode
    from joint_observer.nodes.velocity_filler import VelocityFillerNode

    joints = [f'joint_{i}' for i in range(n)]
    observer = ObserverNode(context=context, namespace=f'/bench_observer_{n}_{rate:.0f}',
                            parameter_overrides=[Parameter('joints', value=joints),
                                                 Parameter('rate', value=rate)])
    filler = VelocityFillerNode(context=context, namespace=f'/bench_filler_{n}_{rate:.0f}',
                                parameter_overrides=[Parameter('rate', value=rate)])
    via_rclpy = VelocityFillerNode(context=context,
                                   namespace=f'/bench_filler_rclpy_{n}_{rate:.0f}',
                                   parameter_overrides=[Parameter('rate', value=rate)])

    def rclpy_path(data: bytes) -> None:
        msg = deserialize_message(data, JointState)
        velocity = via_rclpy.filler.fill(msg, via_rclpy.get_clock().now().nanoseconds)
        if velocity is not None:
            msg.velocity = velocity.tolist()
            via_rclpy.filled.publish(msg)

    callbacks = {'observer': observer._on_joint_state,  # noqa: SLF001 - the subscription's callback
                 'filler': filler._on_joint_state,  # noqa: SLF001
                 'filler via rclpy messages': rclpy_path}
    return callbacks, (observer, filler, via_rclpy)


def measure(n: int, rate: float, blocks: int, context: object) -> dict[str, float]:
    """The best CPU per message (s) of each system over ``blocks`` blocks (+1 warm-up)."""
    under_test, nodes = systems(n, rate, context)
    stream = messages(n, rate, BLOCK * (blocks + 1))
    best = dict.fromkeys(under_test, math.inf)
    try:
        for b in range(blocks + 1):
            block = stream[b * BLOCK:(b + 1) * BLOCK]
            for name, callback in under_test.items():
                t0 = time.process_time()  # CLOCK_PROCESS_CPUTIME_ID: ns, not psutil's 10 ms ticks
                for data in block:
                    callback(data)
                if b:  # block 0 warms the caches and the discretizations up
                    best[name] = min(best[name], (time.process_time() - t0) / BLOCK)
    finally:
        for node in nodes:
            node.destroy_node()
    return best


def main() -> None:
    """CPU per message: filler / observer, 6 and 14 joints, 500 Hz and 1 kHz."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--blocks', type=int, help=f'timed blocks of {BLOCK} messages (default 10)')
    args = p.parse_args()
    blocks = args.blocks or (2 if args.quick else 10)
    header('velocity filler: CPU per message against the observer')
    private_ros_graph()
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(args=['bench_filler'], context=context)
    try:
        for n in (6, 14):
            for rate in (500.0, 1000.0):
                best = measure(n, rate, blocks, context)
                tag = f'{n} joints {rate:.0f} Hz'
                for name, seconds in best.items():
                    figure(f'CPU per message {name}, {tag}', seconds * 1e6, 'us',
                           f'best of {blocks} blocks of {BLOCK}')
                figure(f'filler / observer, {tag}', best['filler'] / best['observer'], '',
                       'target <= 1')
                figure(f'filler via rclpy / filler, {tag}',
                       best['filler via rclpy messages'] / best['filler'], '',
                       'what the CDR splice saves')
    finally:
        rclpy.try_shutdown(context=context)


if __name__ == '__main__':
    main()
