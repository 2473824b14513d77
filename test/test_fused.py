"""joint_observer.fused: the one compiled call per message gives what the Python path gives.

A seeded stream of serialized JointState messages with every kind of trouble (NaN and
out-of-range readings, stamps repeated, going back, far back, ahead of the clock, gaps,
jittered dts, spikes and runs of spikes for the outlier gate, other joints, reordered and
missing names, a changed frame_id, garbage in the padding, truncated bytes, a big-endian
header, efforts with NaN, reported velocities with NaN) goes through two pipelines: one by
``ObserverPipeline.process`` only, the other as the nodes take it (the compiled call first,
the Python path for what it leaves, its names learned after a message the Python path
used). The outputs (the observer's estimate and the filler's message), the states, the
counts and the innovation statistics are the same to the bit, and the compiled call takes
most messages. Skipped where numba does not compile (the nodes then keep the Python path).
"""

from __future__ import annotations

import numpy as np
import pytest

from joint_observer.cdr import CdrError, JointStateEncoder, decode_joint_state_at, replace_velocity
from joint_observer.core.compiled import COMPILED
from joint_observer.core.config import parse_observer, parse_velocity_filler
from joint_observer.core.stream.filler import VelocityFiller
from joint_observer.core.stream.pipeline import ObserverPipeline
from joint_observer.fused import NOT_TAKEN, OUTLIER, TAKEN, fused_step

pytestmark = pytest.mark.skipif(not COMPILED, reason='numba does not compile here')

J = 7
NAMES = [f'joint{i + 1}' for i in range(J)]
MS = 1_000_000
T0 = 5_000_000_000


def stream(seed: int, count: int = 3000) -> list[tuple[bytes, int]]:  # noqa: C901, PLR0912, PLR0915
    """(message bytes, receive time ns): mostly clean 1 kHz samples, with troubles."""
    rng = np.random.default_rng(seed)
    clean = JointStateEncoder(NAMES)
    out = []
    t = T0
    q = rng.uniform(-1, 1, J)
    spike_run = 0
    for _ in range(count):
        t += MS
        q = q + 1e-3 * rng.standard_normal(J)
        position, effort = q.copy(), rng.uniform(-5, 5, J)
        velocity = rng.uniform(-1, 1, J)
        stamp, names, encoder = t, NAMES, clean
        r = rng.random()
        if spike_run:
            position[2] += 2.0
            spike_run -= 1
        elif r < 0.01:
            position[rng.integers(J)] = np.nan
        elif r < 0.015:
            position[0] = 1e5  # beyond max_position
        elif r < 0.02:
            stamp = t - 3 * MS  # back in time
        elif r < 0.025:
            stamp = t - MS  # a repeat of the last stamp
        elif r < 0.03:
            t += 300 * MS  # a gap beyond the timeout
            stamp = t
        elif r < 0.033:
            stamp = t + 5_000_000_000  # ahead of the clock
        elif r < 0.036:
            stamp = 0
        elif r < 0.05:
            stamp = t + int(rng.integers(-300_000, 300_000))  # jitter: new dts
        elif r < 0.06:
            position[4] += 1.0  # a spike for the gate
        elif r < 0.062:
            spike_run = 14  # a run of spikes: re-initialized
        elif r < 0.07:
            effort[1] = np.nan
        elif r < 0.08:
            velocity[3] = np.nan
        elif r < 0.085:
            order = rng.permutation(J)
            names = [NAMES[i] for i in order]
            position, effort, velocity = position[order], effort[order], velocity[order]
            encoder = JointStateEncoder(names)
        elif r < 0.09:
            names = ['gripper']
            position, effort, velocity = position[:1], effort[:1], velocity[:1]
            encoder = JointStateEncoder(names)
        elif r < 0.093:
            names = NAMES[:-1]  # a joint missing
            position, effort, velocity = position[:-1], effort[:-1], velocity[:-1]
            encoder = JointStateEncoder(names)
        elif r < 0.097:
            encoder = JointStateEncoder(NAMES, frame_id='base')
        sec, nanosec = divmod(stamp, 1_000_000_000)
        data = bytearray(encoder.encode(sec, nanosec, position, velocity, effort))
        r = rng.random()
        if r < 0.01:
            data = data[:int(rng.integers(1, len(data)))]  # truncated
        elif r < 0.015:
            data[1] = 0  # big-endian header on little-endian bytes
        elif r < 0.03:
            data[13 + 1] = 7  # garbage in the frame_id's... length: malformed or not
        elif r < 0.04 and not encoder.frame_id:
            data[17] = 0xAB  # garbage in the padding after the empty frame_id: decoded anew
        out.append((bytes(data), t + 200_000))
    return out


CONFIGS = {
    'default': {},
    'gate': {'outlier_threshold': 5.0, 'outlier_run_limit': 10},
    'effort input, time-varying': {'input_source': 'joint_states', 'model': 'damped_joint',
                                   'damping': [0.5] * J, 'gain': [1.0] * J,
                                   'kalman_steady_state': False},
    'adaptation, held samples': {'process_noise_adaptation': True, 'held_samples': True,
                                 'outlier_threshold': 4.0},
}


def same(a: ObserverPipeline, b: ObserverPipeline) -> None:
    """The pipelines' states and counts are equal to the bit."""
    assert (a.used, a.drops, a.resets, a.last_stamp, a.last_arrival, a.jump_stamp) == (
        b.used, b.drops, b.resets, b.last_stamp, b.last_arrival, b.jump_stamp)
    np.testing.assert_array_equal(a.outliers, b.outliers)
    assert a.innovations.count == b.innovations.count
    assert a.innovations.total.tobytes() == b.innovations.total.tobytes()
    assert a.innovations.total_sq.tobytes() == b.innovations.total_sq.tobytes()
    for name in ('x', 'P', 'stamp'):
        x, y = getattr(a.estimator, name), getattr(b.estimator, name)
        assert (x is None) == (y is None)
        if x is not None:
            assert np.asarray(x).tobytes() == np.asarray(y).tobytes(), name


def estimate_bytes(encoder: JointStateEncoder, estimate: object) -> bytes | None:
    if estimate is None:
        return None
    sec, nanosec = divmod(estimate.stamp, 1_000_000_000)  # type: ignore[attr-defined]
    return encoder.encode(sec, nanosec, estimate.position,  # type: ignore[attr-defined]
                          estimate.velocity, estimate.effort)  # type: ignore[attr-defined]


def python_estimate(pipeline: ObserverPipeline, encoder: JointStateEncoder, data: bytes,
                    now: int) -> bytes | None:
    """The observer's Python path: decode, ``process``, encode (None: dropped)."""
    try:
        _, msg, _ = decode_joint_state_at(data)
    except CdrError as error:
        pipeline.count_drop(error.reason)
        return None
    return estimate_bytes(encoder, pipeline.process(msg, now))


def python_fill(filler: VelocityFiller, data: bytes, now: int) -> bytes | None:
    """The filler's Python path: decode, ``fill``, the velocity replaced (None: dropped)."""
    try:
        raw, msg, at = decode_joint_state_at(data)
    except CdrError as error:
        filler.count_drop(error.reason)
        return None
    velocity = filler.fill(msg, now)
    return None if velocity is None else replace_velocity(raw, at, velocity, msg.effort)


@pytest.mark.parametrize('name', list(CONFIGS))
def test_the_observer_step_is_the_python_path_to_the_bit(name: str) -> None:
    config = parse_observer({'joints': NAMES, **CONFIGS[name]})
    python, nodes = ObserverPipeline(config), ObserverPipeline(config)
    encoder = JointStateEncoder(NAMES)
    step = fused_step(nodes, encoder.template())
    assert step is not None
    codes = {TAKEN: 0, OUTLIER: 0, NOT_TAKEN: 0}
    for k, (data, now) in enumerate(stream(seed=len(name))):
        expected = python_estimate(python, encoder, data, now)
        code = step(data, now)
        codes[code] += 1
        if code == TAKEN:
            got = step.output
        elif code == OUTLIER:
            estimate = step.estimate()
            nodes._count_used(estimate)
            got = step.output
            assert got == estimate_bytes(encoder, estimate)
        else:
            got = python_estimate(nodes, encoder, data, now)
            if got is not None:
                step.learn(data)
        assert got == expected, f'message {k}'
        same(python, nodes)
    assert codes[TAKEN] > 0.6 * sum(codes.values())
    assert step._booked is not None
    if CONFIGS[name].get('outlier_threshold'):
        assert codes[OUTLIER] > 0
        assert python.drops['outlier'] > 0


@pytest.mark.parametrize('keep', [False, True])
def test_the_filler_step_is_the_python_path_to_the_bit(keep: bool) -> None:
    config = parse_velocity_filler({'keep_reported_velocity': keep})
    python, nodes = VelocityFiller(config), VelocityFiller(config)
    fast = None
    taken = 0
    for k, (data, now) in enumerate(stream(seed=7 + keep)):
        expected = python_fill(python, data, now)
        code = NOT_TAKEN
        if fast is not None and nodes.pipelines.get(fast[0]) is fast[1].pipeline:
            code = fast[1](data, now)
        if code >= 0:
            assert fast is not None
            nodes.pipelines.move_to_end(fast[0])
            if code == OUTLIER:
                fast[1].pipeline._count_used(fast[1].estimate())
            got = fast[1].output
            taken += 1
        else:
            got = python_fill(nodes, data, now)
            if got is not None:
                key = next(reversed(nodes.pipelines))
                if fast is None or fast[0] != key:
                    step = fused_step(nodes.pipelines[key], keep_velocity=keep)
                    assert step is not None
                    fast = (key, step)
                fast[1].learn(data)
        assert got == expected, f'message {k}'
        assert (python.used, python.drops, python.resets) == (nodes.used, nodes.drops,
                                                                nodes.resets)
    assert taken > 1500
