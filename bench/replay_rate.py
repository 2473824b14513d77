"""Offline replay: samples per second of ``replay()`` against reading the same bag alone.

A rosbag2 MCAP bag of JointState samples at 1 kHz (a noisy sine, efforts, as sim_joint
records them) is written with BagWriter in a temporary directory. Timed, interleaved,
best of a few runs:

- read: ``read_messages(bag, [topic])`` iterated to the end (read and CDR-decode);
- replay: ``joint_observer.offline.replay.replay(bag, config)`` (read, decode, the observer
  pipeline on every message, the result arrays).

The ratio replay / read is the figure. The pipeline's own cost per message
(ObserverPipeline.process on the decoded rosbags messages) is printed too, so the
difference can be accounted for: replay ~ read + pipeline + assembly.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
from _common import figure, header, parser

from joint_observer.bags import BagWriter, msg_class, read_messages
from joint_observer.core.config import ObserverConfig, parse_observer
from joint_observer.core.stream.pipeline import ObserverPipeline
from joint_observer.offline.replay import replay

TOPIC = '/joint_states'


def write_bag(path: Path, samples: int, n_joints: int) -> None:
    """``samples`` JointState messages of ``n_joints`` joints, 1 ms apart, log time = stamp."""
    JointState = msg_class('sensor_msgs/msg/JointState')
    Header, Time = msg_class('std_msgs/msg/Header'), msg_class('builtin_interfaces/msg/Time')
    rng = np.random.default_rng(0)
    names = [f'joint{i + 1}' for i in range(n_joints)]
    no_velocity = np.array([], dtype=np.float64)
    with BagWriter(path) as writer:
        writer.add_topic(TOPIC, 'sensor_msgs/msg/JointState', qos='sensor_data')
        for k in range(samples):
            t = 1_000_000_000 + k * 1_000_000
            q = 0.5 * np.sin(2e-3 * k + np.arange(n_joints)) + 0.01 * rng.standard_normal(n_joints)
            writer.write(TOPIC, t, JointState(
                header=Header(stamp=Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000),
                              frame_id=''),
                name=names, position=q, velocity=no_velocity, effort=np.zeros(n_joints)))


def time_read(bag: Path) -> tuple[float, int]:
    """Seconds to read and decode every message, and how many there were."""
    t0 = time.perf_counter()
    count = sum(1 for _ in read_messages(bag, [TOPIC]))
    return time.perf_counter() - t0, count


def time_replay(bag: Path, config: ObserverConfig) -> tuple[float, int]:
    """Seconds of replay(), and how many estimates it gave."""
    t0 = time.perf_counter()
    result = replay(bag, config)
    return time.perf_counter() - t0, len(result.stamps)


def time_pipeline(bag: Path, config: ObserverConfig) -> float:
    """Seconds of ObserverPipeline.process over the bag's already decoded messages."""
    messages = [(m.log_time, m.msg) for m in read_messages(bag, [TOPIC])]
    pipeline = ObserverPipeline(config)
    t0 = time.perf_counter()
    for log_time, msg in messages:
        pipeline.process(msg, now=log_time)
    return time.perf_counter() - t0


def bench(samples: int, n_joints: int, repeats: int, estimator: str) -> None:
    """Figures for one bag size and joint count."""
    config = parse_observer({'joints': [f'joint{i + 1}' for i in range(n_joints)],
                             'model': 'damped_joint', 'input_source': 'joint_states',
                             'estimator': estimator})
    with tempfile.TemporaryDirectory(prefix='jo-bench-') as tmp:
        bag = Path(tmp) / 'bag'
        t0 = time.perf_counter()
        write_bag(bag, samples, n_joints)
        written = time.perf_counter() - t0
        read, replayed, piped = float('inf'), float('inf'), float('inf')
        for _ in range(repeats):
            t_read, count = time_read(bag)
            t_replay, estimates = time_replay(bag, config)
            read, replayed = min(read, t_read), min(replayed, t_replay)
            piped = min(piped, time_pipeline(bag, config))
    label = f'N={n_joints} {estimator}'
    print(f'bag: {samples} samples of {n_joints} joint(s), MCAP, written in {written:.1f} s; '
          f'{estimates} estimates')
    figure(f'read {label}', count / read, 'samples/s', f'{read / count * 1e6:.1f} us/sample')
    figure(f'replay {label}', count / replayed, 'samples/s',
           f'{replayed / count * 1e6:.1f} us/sample')
    figure(f'pipeline alone {label}', count / piped, 'samples/s',
           f'{piped / count * 1e6:.1f} us/sample')
    figure(f'replay / read {label}', read / replayed, '', 'target >= 0.8')


def main() -> None:
    """Replay against read for 1 and 7 joints."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--samples', type=int, help='samples in the bag (default 300000)')
    p.add_argument('--estimator', default='kalman',
                   choices=('kalman', 'luenberger', 'finite_difference'))
    args = p.parse_args()
    samples = args.samples or (20_000 if args.quick else 300_000)
    repeats = 1 if args.quick else 3
    header('offline replay: replay() against reading the bag alone')
    print(f'best of {repeats} interleaved runs')
    for n_joints in (1, 7):
        bench(samples, n_joints, repeats, args.estimator)


if __name__ == '__main__':
    main()
