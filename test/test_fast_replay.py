"""The bulk path (ObserverPipeline.process_arrays) gives the node's floats and counts to the bit.

The observer node calls ObserverPipeline.process once per message; replay runs
process_arrays over the whole stream, which steps clean messages with the Kalman filter's
(or the bank's) compiled kernel and hands everything else to process. Fed the same messages,
both must give the same estimates (float64 bytes), drops, resets and outlier counts: on a
stream built to hit every branch (jittered stamps, gaps, a backward jump, stale and
duplicated stamps, NaN, out-of-range values, names reordered, missing or unknown, spikes
through the outlier gate, zero and future stamps) for each filter setting. And the kernel
gives the same bits interpreted (NUMBA_DISABLE_JIT=1) as compiled.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from collections import Counter
from types import SimpleNamespace

import numpy as np
import pytest

from joint_observer.core import config as cfg
from joint_observer.core.compiled import COMPILED
from joint_observer.core.stream.arrays import message_arrays
from joint_observer.core.stream.messages import split_ns
from joint_observer.core.stream.pipeline import ObserverPipeline

MS = 1_000_000
T0 = 50 * 1_000_000_000
JOINTS = ('a', 'b', 'c')


def joint_state(stamp, names, position, effort=()):
    sec, nanosec = split_ns(stamp)
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec)),
                           name=list(names), position=list(position), velocity=[],
                           effort=list(effort))


def nasty_stream(seed: int = 3, T: int = 6000):  # noqa: C901, PLR0912 - a case per trouble
    """(messages, log_times): a 1 kHz jittered stream with every kind of trouble in it."""
    rng = np.random.default_rng(seed)
    t = T0 + np.cumsum(rng.integers(900_000, 1_100_000, T))
    truth = np.cumsum(np.cumsum(rng.normal(0.0, 0.05, (T, 3)), axis=0), axis=0) * 1e-3
    y = truth + rng.normal(0.0, 1e-3, (T, 3))
    effort = rng.normal(0.0, 1.0, (T, 3))
    messages, logs = [], []
    for k in range(T):
        names, q, e, stamp = list(JOINTS), list(y[k]), list(effort[k]), int(t[k])
        trouble = k % 97
        if trouble == 5:
            q[1] = float('nan')
        elif trouble == 11:
            q[2] = 1e6  # out of range
        elif trouble == 17:
            names, q, e = names[::-1], q[::-1], e[::-1]  # reordered: still good
        elif trouble == 23:
            names = ['a', 'b']
            q, e = q[:2], e[:2]  # missing joint
        elif trouble == 29:
            names = ['x', 'y', 'z']  # other joints
        elif trouble == 31:
            q[0] += 0.5  # a spike for the gate
        elif trouble == 37:
            e[0] = float('inf')
        elif trouble == 41:
            stamp = 0
        elif trouble == 43:
            stamp = int(t[k - 1])  # a repeated stamp
        elif trouble == 47:
            stamp += 10 ** 9  # a second in the future of its log time
        elif trouble == 53:
            e = []  # no effort
        messages.append(joint_state(stamp, names, q, e))
        logs.append(int(t[k]) + 200_000)
        if k == 2000:  # a gap of 0.3 s
            t[k + 1:] += 300 * MS
        if k == 4000:  # time jumps back 2 s, for good
            t[k + 1:] -= 2000 * MS
    return messages, logs


def per_message(config, messages, logs):
    pipeline = ObserverPipeline(config)
    rows, states, efforts = [], [], []
    for k, (m, log) in enumerate(zip(messages, logs, strict=True)):
        est = pipeline.process(m, now=log)
        if est is not None:
            rows.append(k)
            states.append(est.state)
            efforts.append(est.effort)
    return pipeline, np.array(rows), np.array(states), np.array(efforts)


SETTINGS = {
    'steady_state': {},
    'time_varying': {'kalman_steady_state': False},
    'gate': {'outlier_threshold': 5.0, 'outlier_run_limit': 3},
    'no_input': {'input_source': 'none'},
    'damped_joint': {'model': 'damped_joint', 'damping': [0.5], 'gain': [1.0],
                     'input_source': 'joint_states', 'process_noise': [100.0]},
    # the bank of filters (the model-free default for white jerk) has a compiled run too
    'bank': {'estimator': 'kalman_bank', 'model': 'white_jerk', 'outlier_threshold': 0.0,
             'held_samples': True, 'process_noise': [1e4]},
}


@pytest.mark.parametrize('name', sorted(SETTINGS))
def test_process_arrays_is_process_to_the_bit(name):
    raw = {'joints': list(JOINTS), 'estimator': 'kalman', 'timeout': 0.1, 'max_position': 100.0,
           'max_future': 0.5, 'encoder_noise': [1e-3], 'process_noise': [10.0],
           'input_source': 'joint_states'} | SETTINGS[name]
    config = cfg.parse_observer(raw)
    messages, logs = nasty_stream()
    ref, rows, states, efforts = per_message(config, messages, logs)
    pipeline = ObserverPipeline(config)
    out = pipeline.process_arrays(message_arrays(messages, logs))
    assert out.rows.tolist() == rows.tolist()
    assert out.state.tobytes() == states.tobytes()
    assert out.effort.tobytes() == efforts.tobytes()
    assert pipeline.drops == ref.drops
    assert pipeline.resets == ref.resets
    assert pipeline.used == ref.used
    assert pipeline.outliers.tolist() == ref.outliers.tolist()
    # the stream did hit the branches it was built for
    assert ref.resets['gap'] >= 1
    assert ref.resets['time_jump_backward'] == 1
    assert {'non_finite', 'out_of_range', 'missing_joint', 'other_joints', 'zero_stamp',
            'stamp_in_future', 'stamp_not_increasing'} <= set(ref.drops)
    if name == 'gate':
        assert ref.drops['outlier'] > 0


def test_luenberger_goes_message_by_message():
    config = cfg.parse_observer({'joints': list(JOINTS), 'estimator': 'luenberger',
                                 'model': 'damped_joint', 'timeout': 0.1,
                                 'max_position': 100.0, 'input_source': 'joint_states'})
    messages, logs = nasty_stream(T=1500)
    ref, _, states, _ = per_message(config, messages, logs)
    pipeline = ObserverPipeline(config)
    out = pipeline.process_arrays(message_arrays(messages, logs))
    assert out.state.tobytes() == states.tobytes()
    assert Counter(pipeline.drops) == Counter(ref.drops)


KERNEL_BITS = textwrap.dedent("""
    import hashlib, numpy as np
    from joint_observer.core.estimators.kalman import Kalman
    from joint_observer.core.models.white_acceleration import WhiteAcceleration
    from joint_observer.core.estimators.gate import GateSettings
    rng = np.random.default_rng(7)
    t = 10**9 + np.cumsum(rng.integers(990_000, 1_010_000, 400))
    Y = np.cumsum(rng.normal(0, 1e-3, (400, 2)), axis=0)
    Y[100, 0] += 1.0
    k = Kalman([WhiteAcceleration()] * 2, np.diag([0.0, 3.0]), [1e-6, 4e-6],
               gate=GateSettings(4.0, 2))
    b = k.batch(t, Y)
    k2 = Kalman([WhiteAcceleration()] * 2, np.diag([0.0, 3.0]), [1e-6, 4e-6],
                steady_state=False)
    b2 = k2.batch(t, Y)
    print(hashlib.sha256(b.state.tobytes() + b2.state.tobytes()).hexdigest())
""")


@pytest.mark.skipif(not COMPILED, reason='numba is not installed: nothing compiled to compare')
def test_kernel_interpreted_gives_the_compiled_bits():
    def run(env_extra):
        import os
        env = os.environ | env_extra
        done = subprocess.run([sys.executable, '-c', KERNEL_BITS], env=env, check=True,
                              capture_output=True, text=True, timeout=600)
        return done.stdout.strip()
    assert run({'NUMBA_DISABLE_JIT': '1'}) == run({})


def test_compile_readies_every_kernel(capsys):
    from joint_observer.cli import main
    from joint_observer.core.stream.warm import KERNELS

    assert main(['compile']) == 0
    printed = capsys.readouterr().out
    if not COMPILED:
        assert 'nothing to compile' in printed
        return
    for name in [*KERNELS, 'bag reading and writing']:
        assert f'{name}: ready in ' in printed
