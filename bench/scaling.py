"""Joint scaling: cost per JointState message at 1, 7, 32 and 128 joints.

In process, on prebuilt rclpy ``sensor_msgs/JointState`` messages (names, positions,
efforts, stamps 1 ms apart, as sim_joint publishes them):

- pipeline: ObserverPipeline.process, the code the node and the replay share;
- node: ObserverNode._on_joint_state called directly on the messages' CDR bytes, as its
  raw subscription hands them over (decoding, the pipeline, encoding and publishing
  joint_states_estimated and, for kalman, the covariance message; nobody subscribes).

Cost per message is the best of a few runs over the messages; each ratio is to 1 joint
in the same process.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from _common import figure, header, parser, private_ros_graph

from joint_observer.core.config import ObserverConfig, parse_observer
from joint_observer.core.stream.pipeline import ObserverPipeline

JOINTS = (1, 7, 32, 128)
ESTIMATORS = ('kalman', 'luenberger', 'finite_difference')


def messages(n_joints: int, count: int) -> list[Any]:
    """``count`` rclpy JointState messages of ``n_joints`` joints, stamps 1 ms apart."""
    from sensor_msgs.msg import JointState

    rng = np.random.default_rng(n_joints)
    names = [f'joint{i + 1}' for i in range(n_joints)]
    out = []
    for k in range(count):
        msg = JointState(name=names, position=(0.01 * rng.standard_normal(n_joints)).tolist(),
                         effort=[0.0] * n_joints)
        msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + k // 1000, (k % 1000) * 1_000_000
        out.append(msg)
    return out


def config(n_joints: int, estimator: str) -> ObserverConfig:
    """An observer config for ``n_joints`` joints (the lesson's joint) and ``estimator``."""
    return parse_observer({'joints': [f'joint{i + 1}' for i in range(n_joints)],
                           'model': 'damped_joint', 'input_source': 'joint_states',
                           'estimator': estimator})


def cost(step: Callable[[Any], object], msgs: list[Any], repeats: int, warmup: int = 50,
         form: Callable[[Any], Any] = lambda m: m) -> float:
    """Best time per message (s) of ``step(form(msg))`` over ``msgs`` (the first warm up).

    Short runs, many of them, the fastest kept: on a shared machine the least disturbed
    run is the closest to the cost itself. Each run restamps the messages 1 ms after the
    last stamp, so the estimator sees one steady stream; ``form`` (e.g. serializing) is
    applied before the clock starts.
    """
    for m in msgs[:warmup]:
        step(form(m))
    rest = msgs[warmup:]
    last = msgs[warmup - 1].header.stamp
    k = last.sec * 1000 + last.nanosec // 1_000_000
    best = float('inf')
    for _ in range(repeats):
        for m in rest:
            k += 1
            m.header.stamp.sec, m.header.stamp.nanosec = k // 1000, (k % 1000) * 1_000_000
        items = [form(m) for m in rest]
        t0 = time.perf_counter()
        for m in items:
            step(m)
        best = min(best, (time.perf_counter() - t0) / len(rest))
    return best


def pipeline_costs(count: int, repeats: int) -> dict[str, dict[int, float]]:
    """Cost per message of ObserverPipeline.process, per estimator and joint count."""
    out: dict[str, dict[int, float]] = {}
    for estimator in ESTIMATORS:
        out[estimator] = {}
        for n in JOINTS:
            pipeline = ObserverPipeline(config(n, estimator))
            out[estimator][n] = cost(pipeline.process, messages(n, count), repeats)
    return out


def node_costs(count: int, repeats: int) -> dict[str, dict[int, float]]:
    """Cost per message of the observer node's callback, per estimator and joint count."""
    private_ros_graph()
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message

    from joint_observer.nodes.observer import ObserverNode

    out: dict[str, dict[int, float]] = {}
    rclpy.init()
    try:
        for estimator in ESTIMATORS:
            out[estimator] = {}
            for n in JOINTS:
                overrides = [
                    Parameter('joints', Parameter.Type.STRING_ARRAY,
                              [f'joint{i + 1}' for i in range(n)]),
                    Parameter('estimator', Parameter.Type.STRING, estimator)]
                node = ObserverNode(parameter_overrides=overrides)
                try:
                    out[estimator][n] = cost(node._on_joint_state, messages(n, count),  # noqa: SLF001
                                             repeats, form=serialize_message)
                finally:
                    node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return out


def report(label: str, costs: dict[str, dict[int, float]]) -> None:
    """Print cost per message and the ratio to 1 joint."""
    for estimator, by_n in costs.items():
        for n, c in by_n.items():
            figure(f'{label} {estimator} N={n}', c * 1e6, 'us/message',
                   f'{c / by_n[1]:.2f}x the cost of 1 joint')


def main() -> None:
    """Cost per message at 1, 7, 32 and 128 joints, through the pipeline and the node."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--no-node', action='store_true', help='skip the node callback figures')
    args = p.parse_args()
    count = 250 if args.quick else 450
    repeats = 3 if args.quick else 20
    header('joint scaling: cost per JointState message')
    print(f'{count - 50} messages per run, best of {repeats} runs')
    report('pipeline', pipeline_costs(count, repeats))
    if not args.no_node:
        report('node callback', node_costs(count, repeats))


if __name__ == '__main__':
    main()
