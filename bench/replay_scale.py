"""Replay and smooth at scale: a 1-hour, 1 kHz, 7-joint JointState log (3.6 M messages).

The log is generated (seeded): per joint a white-acceleration random walk sampled at
1 kHz, the position read through an encoder (noise and a quantization step), the velocity
as a driver fills it (the finite difference of the encoder positions) and the effort
(a gain times the acceleration, plus noise). It is encoded with
``joint_observer.bags.bulk.encode_joint_states`` and written with ``write_raw_bag`` into a
temporary directory. Printed: file size, encode and write messages/s, read + decode
messages/s of ``read_joint_state_arrays`` on the whole log, and of
``read_messages_tolerant`` on a 1-minute slice (the baseline), and their ratio.

Then, on the same log, end to end: ``replay --config -o`` (read in bulk, estimate with
the node's compiled kernel, write the estimates as MCAP: the issue's 10 s budget) and
``smooth --config`` without output (read, forward pass, RTS pass), each in messages/s and
as a ratio to read + decode. The log is synced to disk before these: a robot's bag is on
disk already, and 1.2 GB of its dirty pages would throttle the replay's own write.

Each large step runs once (a 1-hour log is a few GB of memory traffic; the machine is
shared, so the load average in the header is part of the figure). :func:`rows` takes the
rows: each takes the bag path and the arrays read, and returns (name, messages/s).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from _common import figure, header, parser

from joint_observer.bags import read_messages_tolerant
from joint_observer.bags.bulk import (
    JointStateArrays,
    RawMessages,
    encode_joint_states,
    read_joint_state_arrays,
    write_raw_bag,
)

TOPIC = '/joint_states'
JOINT_STATE = 'sensor_msgs/msg/JointState'
T0 = 1_700_000_000_000_000_000  # ns
#: a row: (bag, the arrays read) -> (figure name, messages/s)
Row = Callable[[Path, JointStateArrays], tuple[str, float]]


def generate_log(seconds: float, joints: int = 7, rate_hz: float = 1000.0, seed: int = 0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stamps (ns) and (T, joints) position (rad), velocity (rad/s), effort (N m)."""
    rng = np.random.default_rng(seed)
    n = round(seconds * rate_hz)
    dt = 1.0 / rate_hz
    stamps = T0 + np.round(np.arange(n) * dt * 1e9).astype(np.int64)
    acceleration = rng.normal(0.0, 2.0, size=(n, joints))  # rad/s^2, white
    velocity = np.cumsum(acceleration * dt, axis=0)
    position = np.cumsum(velocity * dt, axis=0)
    step = 2 * np.pi / 2**17  # a 17-bit encoder
    measured = np.round((position + rng.normal(0.0, 1e-4, size=position.shape)) / step) * step
    driver_velocity = np.vstack([np.zeros((1, joints)), np.diff(measured, axis=0) / dt])
    effort = 0.8 * acceleration + rng.normal(0.0, 0.05, size=position.shape)
    return stamps, measured, driver_velocity, effort


def write_log(path: Path, stamps: np.ndarray, position: np.ndarray, velocity: np.ndarray,
              effort: np.ndarray) -> tuple[float, float]:
    """Encode and write the log as a bag at ``path``; (encode s, write s)."""
    names = [f'joint{i + 1}' for i in range(position.shape[1])]
    t0 = time.perf_counter()
    buffer, offsets = encode_joint_states(names, stamps, position, velocity, effort)
    t1 = time.perf_counter()
    write_raw_bag(path, {TOPIC: (JOINT_STATE, RawMessages(stamps, buffer, offsets))},
                  qos={TOPIC: 'sensor_data'})
    return t1 - t0, time.perf_counter() - t1


def read_rate(path: Path) -> tuple[JointStateArrays, float]:
    """The arrays of the bag and read + decode messages/s of read_joint_state_arrays."""
    t0 = time.perf_counter()
    arrays, _ = read_joint_state_arrays(path, TOPIC)
    return arrays, len(arrays) / (time.perf_counter() - t0)


def tolerant_rate(path: Path) -> float:
    """Read + decode messages/s of read_messages_tolerant (rosbags, a message at a time)."""
    t0 = time.perf_counter()
    messages, _ = read_messages_tolerant(path, [TOPIC])
    return len(messages) / (time.perf_counter() - t0)


def rows(bag: Path, arrays: JointStateArrays, extra: Sequence[Row], read: float) -> None:
    """Print the extra rows (replay, smooth, ...) and their ratio to read + decode."""
    for row in extra:
        name, rate = row(bag, arrays)
        figure(name, rate / 1e6, 'M messages/s', f'{rate / read:.3f} x read + decode')


#: the observer section the replay and smooth rows run with: the generator's joints
PARAMS = {'rate': 1000.0, 'encoder_noise': [1e-4], 'process_noise': [4e-3],
          'max_position': 1e6}


def replay_row(bag: Path, arrays: JointStateArrays) -> tuple[str, float]:
    """``joint-observer replay BAG --config -o OUT`` as a user runs it: a process of its own.

    End to end: the interpreter and its imports, reading, estimating, writing the MCAP.
    The same replay in this process is timed too, split into read + estimate and write.
    """
    import subprocess
    import sys

    import yaml

    from joint_observer.core.config import parse_observer
    from joint_observer.offline.estimate_files import write_bag
    from joint_observer.offline.replay import replay

    joints = list(arrays.name_sets[0])
    params = bag.parent / 'observer.yaml'
    params.write_text(yaml.safe_dump({'/**/observer': {'ros__parameters': {
        'joints': joints, **PARAMS}}}), encoding='utf-8')
    out = bag.parent / 'estimates'
    n = len(arrays)
    t0 = time.perf_counter()
    result = replay(bag, parse_observer({'joints': joints, **PARAMS}))
    t1 = time.perf_counter()
    write_bag(result, out, force=True)
    t2 = time.perf_counter()
    del result
    shutil.rmtree(out)  # the process below writes it afresh, as a first replay does
    os.sync()
    figure('  in this process: read + estimate', n / (t1 - t0) / 1e6, 'M messages/s',
           f'{t1 - t0:.2f} s')
    figure('  in this process: encode + write -o', n / (t2 - t1) / 1e6, 'M messages/s',
           f'{t2 - t1:.2f} s')
    t0 = time.perf_counter()
    subprocess.run([sys.executable, '-m', 'joint_observer.cli', 'replay', str(bag), '--config',  # noqa: S603 - our own interpreter and code
                    str(params), '-o', str(out)], check=True,
                   stdout=subprocess.DEVNULL)
    seconds = time.perf_counter() - t0
    return f'joint-observer replay --config -o, a process ({seconds:.2f} s)', n / seconds


def smooth_row(bag: Path, arrays: JointStateArrays) -> tuple[str, float]:
    """``joint-observer smooth BAG --config`` without -o: read, forward pass, RTS pass."""
    from joint_observer.core.config import parse_observer
    from joint_observer.offline.smooth_bag import smooth_stream
    from joint_observer.offline.streams import read_joint_stream

    config = parse_observer({'joints': list(arrays.name_sets[0]), **PARAMS})
    t0 = time.perf_counter()
    smooth_stream(read_joint_stream(bag, TOPIC), config)
    seconds = time.perf_counter() - t0
    return f'smooth --config, read + smooth ({seconds:.2f} s)', len(arrays) / seconds


def main(extra: Sequence[Row] = (replay_row, smooth_row)) -> None:
    """Generate, write, read and print the figures; ``extra`` rows after them."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--seconds', type=float, default=3600.0, help='log length (s), default 1 h')
    p.add_argument('--slice', type=float, default=60.0, help='baseline slice (s)')
    args = p.parse_args()
    seconds = 20.0 if args.quick else args.seconds
    header('bulk bag I/O: write and read + decode of a 7-joint 1 kHz JointState log')
    with tempfile.TemporaryDirectory() as tmp:
        warm = generate_log(0.5)  # compile (or load) the kernels outside the timings
        write_log(Path(tmp) / 'warm', *warm)
        read_rate(Path(tmp) / 'warm')
        log = generate_log(seconds)
        n = len(log[0])
        bag = Path(tmp) / 'log'
        encode_s, write_s = write_log(bag, *log)
        # the log goes to disk before the timings: a robot's bag is on disk already, and
        # its 1.2 GB of dirty pages would otherwise throttle the replay's own write
        os.sync()
        size = sum(f.stat().st_size for f in bag.iterdir())
        figure('messages', n, '', f'{seconds:g} s at 1 kHz, 7 joints')
        figure('file size', size / 2**20, 'MiB', f'{size / n:.0f} B per message')
        figure('encode (encode_joint_states)', n / encode_s / 1e6, 'M messages/s')
        figure('write (write_raw_bag)', n / write_s / 1e6, 'M messages/s')
        arrays, bulk = read_rate(bag)
        figure('read + decode (read_joint_state_arrays)', bulk / 1e6, 'M messages/s',
               f'{n / bulk:.2f} s')
        cut = min(n, round(args.slice * 1000))
        slice_bag = Path(tmp) / 'slice'
        write_log(slice_bag, *(a[:cut] for a in log))
        baseline = tolerant_rate(slice_bag)
        figure(f'read_messages_tolerant, {cut / 1000:g} s slice', baseline / 1e6,
               'M messages/s')
        figure('read_joint_state_arrays / read_messages_tolerant', bulk / baseline, 'x')
        rows(bag, arrays, extra, bulk)


if __name__ == '__main__':
    main()
