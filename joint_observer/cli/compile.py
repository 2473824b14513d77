"""``joint-observer compile``: compile the numba kernels into the cache, ahead of the nodes."""

from __future__ import annotations

import argparse

HELP = ('compile the filter kernels (numba) into their on-disk cache now, so the first '
        'observer start does not; example: joint-observer compile')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """No arguments."""
    parser.epilog = ('Run once after an install (colcon build, pip install): the first '
                     'process that finds no cache compiles for about 10 s. The cache is '
                     "kept in __pycache__ beside the package's modules when writable, else in "
                     "the user's cache directory (NUMBA_CACHE_DIR overrides).")


def run(args: argparse.Namespace) -> int:  # noqa: ARG001 - the interface's
    """Compile, and say how long each kernel took."""
    from joint_observer.core.stream.warm import COMPILED, warm

    if not COMPILED:
        print('numba is not installed (or NUMBA_DISABLE_JIT is set): the kernels run as '
              'Python, nothing to compile')
        return 0
    for name, seconds in {**warm(), 'bag reading and writing': _bags(),
                          'the demo verdict': _verdict(),
                          "the nodes' fused step": _fused()}.items():
        print(f'{name}: ready in {seconds:.2f} s')
    return 0


def _fused() -> float:
    """The observer's and the filler's one compiled call (joint_observer.fused); seconds."""
    import time

    from joint_observer.fused import warm_fused

    start = time.perf_counter()
    warm_fused()
    return time.perf_counter() - start


def _bags() -> float:
    """The bulk bag kernels: a tiny bag encoded, written and read back; seconds it took."""
    import tempfile
    import time
    from pathlib import Path

    import numpy as np

    from joint_observer.bags.bulk import (
        RawMessages,
        encode_joint_states,
        read_joint_state_arrays,
        write_raw_bag,
    )

    start = time.perf_counter()
    stamps = np.arange(1, 11, dtype=np.int64) * 1_000_000
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / 'bag'
        data = encode_joint_states(['a'], stamps, np.zeros((10, 1)), None, None)
        write_raw_bag(bag, {'joint_states': ('sensor_msgs/msg/JointState',
                                             RawMessages(stamps, *data))})
        read_joint_state_arrays(bag, 'joint_states')
    return time.perf_counter() - start


def _verdict() -> float:
    """The demo verdict's kernels (core.closed_loop.compiled_band); seconds it took."""
    import time

    from joint_observer.core.closed_loop import compiled_band

    start = time.perf_counter()
    compiled_band.warm()
    return time.perf_counter() - start
