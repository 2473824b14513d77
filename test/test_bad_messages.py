"""Bad messages fed to the live observer and controller nodes, between good ones.

The observer runs in-process (test/ros_fixtures.py) on two joints, fed in lockstep (one
message, then wait for its outcome) with the exact trajectory of
:class:`reliability_fixtures.Trajectory`, so the estimate error is ~1e-12 once converged.
For every bad kind: the node stays up, publishes nothing non-finite and nothing for the bad
message, its ``/diagnostics`` key ``dropped <reason>`` goes up by exactly one, and the
estimate error over the good samples after it is no larger than over those before.

The controller is fed estimates by hand: a non-finite, stale or future one gives zero
torque at once; one it cannot use (missing or unknown joints, wrong lengths) is ignored,
so its watchdog gives zero torque within ``estimate_timeout``; no command is ever
non-finite, and control resumes with the next good estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from reliability_fixtures import (
    NS_PER_S,
    DiagnosticsTap,
    Tap,
    Trajectory,
    all_finite,
    joint_state,
    stamp_of,
    wait_until,
)

pytest.importorskip('rclpy')

from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from joint_observer.nodes.controller import ControllerNode
from joint_observer.nodes.observer import ObserverNode

pytestmark = pytest.mark.ros

JOINTS = ('bm_shoulder', 'bm_elbow')  # unique: tells this observer's /diagnostics apart
PERIOD_NS = 1_000_000  # 1 kHz stamps
TIMEOUT = 15.0  # s for any single thing to happen on a loaded machine
WINDOW = 20  # good samples compared before and after each bad one
TRAJECTORY = Trajectory(q0=(0.3, -0.2), v0=(1.0, -0.5), effort=(0.2, 0.0))
OBSERVER = {
    'joints': list(JOINTS), 'model': 'damped_joint', 'estimator': 'kalman',
    'discretization': 'zoh',
    'damping': [0.5], 'gain': [1.0], 'encoder_noise': [0.01], 'process_noise': [1.0],
    'input_source': 'joint_states', 'timeout': 0.1, 'max_future': 1.0,
    'diagnostics_period': 0.02,
}


@dataclass(frozen=True)
class Bad:
    """One kind of bad message: how to build it from the next good one, and its drop reason."""

    kind: str
    reason: str
    build: Any  # (names, position, effort, stamp, last_stamp) -> JointState


def _with(names=None, position=None, effort=None, velocity=(), stamp=None):
    def build(good_names, good_position, good_effort, good_stamp, last_stamp):
        return joint_state(
            good_names if names is None else names,
            good_position if position is None else position(good_position),
            (good_stamp if stamp is None else stamp(good_stamp, last_stamp)),
            velocity=velocity,
            effort=good_effort if effort is None else effort)
    return build


NAN, INF = math.nan, math.inf
BAD_MESSAGES = [
    Bad('nan_position', 'non_finite', _with(position=lambda q: [NAN, q[1]])),
    Bad('plus_inf_position', 'non_finite', _with(position=lambda q: [q[0], INF])),
    Bad('minus_inf_position', 'non_finite', _with(position=lambda _q: [-INF, -INF])),
    Bad('huge_position', 'out_of_range', _with(position=lambda q: [1e300, q[1]])),
    Bad('position_shorter_than_names', 'length_mismatch', _with(position=lambda q: [q[0]])),
    Bad('position_longer_than_names', 'length_mismatch',
        _with(position=lambda q: [*q, 0.0], effort=[0.2, 0.0])),
    Bad('empty_name_list', 'empty', _with(names=[], position=lambda _q: [], effort=[])),
    Bad('unknown_joint_names', 'other_joints', _with(names=['wrist', 'gripper'])),
    Bad('joint_named_twice', 'duplicate_name', _with(names=[JOINTS[0], JOINTS[0]])),
    Bad('only_some_joints_present', 'missing_joint',
        _with(names=[JOINTS[1]], position=lambda q: [q[1]], effort=[0.0])),
    Bad('stamp_equal_to_the_last', 'stamp_not_increasing', _with(stamp=lambda _s, last: last)),
    Bad('stamp_from_the_past', 'stamp_not_increasing',
        _with(stamp=lambda _s, last: last - 5 * PERIOD_NS)),
    Bad('stamp_far_in_the_past', 'stamp_not_increasing',
        _with(stamp=lambda _s, last: last - 10 * NS_PER_S)),
    Bad('zero_stamp', 'zero_stamp', _with(stamp=lambda _s, _last: 0)),
    Bad('stamp_far_in_the_future', 'stamp_in_future',
        _with(stamp=lambda s, _last: s + 3600 * NS_PER_S)),
    Bad('nan_effort', 'non_finite_effort', _with(effort=[NAN, 0.0])),
    Bad('inf_effort', 'non_finite_effort', _with(effort=[0.2, -INF])),
    Bad('velocity_of_the_wrong_length', 'velocity_length', _with(velocity=[0.0])),
    Bad('effort_of_the_wrong_length', 'effort_length', _with(effort=[0.2, 0.0, 0.0])),
]


class ObserverRig:
    """An in-process observer fed the trajectory in lockstep, its outputs tapped."""

    def __init__(self, ros: Any, params: dict[str, Any]) -> None:
        self.node = ros.start(ObserverNode, params)
        probe = ros.probe('bad_messages_probe')
        self.publisher = probe.create_publisher(JointState, 'joint_states', 10)
        self.estimates = Tap(probe, JointState, 'joint_states_estimated')
        self.covariance = Tap(probe, Float64MultiArray, 'joint_states_estimated/covariance')
        self.diagnostics = DiagnosticsTap(probe, ','.join(params['joints']))
        self.spinner = ros
        self.base = self.node.get_clock().now().nanoseconds - NS_PER_S  # never in the future
        self.k = -1  # index of the last good sample sent
        self.last_stamp = 0
        self.seen = 0  # estimates accounted for
        self.extra: list[Any] = []  # estimates of no good sample
        wait_until(lambda: self.publisher.get_subscription_count() and self.estimates.connected()
                   and self.diagnostics.count, TIMEOUT, 'the observer to connect')

    def next_good(self) -> tuple[list[str], list[float], list[float], int]:
        """Names, position, effort and stamp of the next trajectory sample (not sent)."""
        k = self.k + 1
        q, _ = TRAJECTORY.at(k * PERIOD_NS / NS_PER_S)
        return list(JOINTS), q.tolist(), list(TRAJECTORY.effort), self.base + k * PERIOD_NS

    def skip(self) -> None:
        """Pass over the next sample (its stamp went to a bad message)."""
        self.k += 1

    def send_good(self) -> tuple[np.ndarray, np.ndarray]:
        """Send the next sample, wait for its estimate; return the position and velocity errors.

        Estimates that arrive before it with another stamp are kept in ``extra``: they were
        published for a bad message.
        """
        names, q, effort, stamp = self.next_good()
        self.k += 1
        self.last_stamp = stamp
        self.publisher.publish(joint_state(names, q, stamp, effort=effort))

        def arrived() -> bool:
            return any(stamp_of(m) == stamp for _, m in self.estimates.since(self.seen))

        wait_until(arrived, TIMEOUT, f'the estimate of good sample {self.k}')
        new = [m for _, m in self.estimates.since(self.seen)]
        at = next(i for i, m in enumerate(new) if stamp_of(m) == stamp)
        self.extra.extend(new[:at])
        self.seen += at + 1
        msg = new[at]
        q_true, v_true = TRAJECTORY.at(self.k * PERIOD_NS / NS_PER_S)
        order = [list(msg.name).index(j) for j in JOINTS]
        return (np.abs(np.asarray(msg.position)[order] - q_true),
                np.abs(np.asarray(msg.velocity)[order] - v_true))

    def converge(self, tolerance: float = 1e-9, limit: int = 3000) -> None:
        """Send good samples until the velocity error is below ``tolerance`` (rad/s)."""
        for _ in range(limit):
            _, dv = self.send_good()
            if dv.max() < tolerance:
                return
        pytest.fail(f'the estimate did not converge to {tolerance:g} rad/s in {limit} samples')

    def errors(self, n: int) -> tuple[float, float]:
        """Largest position (rad) and velocity (rad/s) errors over n good samples."""
        dq, dv = zip(*(self.send_good() for _ in range(n)), strict=True)
        return float(np.max(dq)), float(np.max(dv))

    def drops(self, reason: str) -> float:
        """The observer's reported count of drops for ``reason`` (from /diagnostics)."""
        return self.diagnostics.number(f'dropped {reason}')

    def wait_for_report(self) -> None:
        """Wait for a /diagnostics report made after everything sent so far was handled.

        The second report from now was published after this call (one may be in flight).
        """
        count = self.diagnostics.count
        wait_until(lambda: self.diagnostics.count >= count + 2, TIMEOUT, 'a fresh /diagnostics')

    def check_outputs_finite(self) -> None:
        """Nothing non-finite on any output topic, innovation statistics included."""
        for _, msg in self.estimates.messages:
            assert all_finite([*msg.position, *msg.velocity, *msg.effort]), msg
        for _, msg in self.covariance.messages:
            assert all_finite(msg.data), msg
        for key, value in self.diagnostics.values.items():
            if key.startswith('innovation'):
                assert math.isfinite(float(value)), (key, value)


@pytest.fixture
def observer_rig(ros):
    rig = ObserverRig(ros, OBSERVER)
    rig.converge()
    return rig


def _feed_bad(rig: ObserverRig, bad: Bad) -> None:
    """Send one bad message built from the next sample's contents; skip that sample."""
    names, q, effort, stamp = rig.next_good()
    rig.publisher.publish(bad.build(names, q, effort, stamp, rig.last_stamp))
    rig.skip()


def test_every_bad_message_is_dropped_counted_by_reason_and_the_estimate_carries_on(
        observer_rig):
    """All the kinds in one observer, one after another, each between good samples."""
    rig = observer_rig
    failures = []
    for bad in BAD_MESSAGES:
        before_q, before_v = rig.errors(WINDOW)
        rig.wait_for_report()
        dropped_before = rig.drops(bad.reason)
        _feed_bad(rig, bad)
        wait_until(lambda b=bad, n=dropped_before: rig.drops(b.reason) >= n + 1
                   or rig.node.pipeline.resets.total(),
                   TIMEOUT, f'/diagnostics to count the {bad.kind} message')
        extra = len(rig.extra)
        after_q, after_v = rig.errors(WINDOW)
        rig.wait_for_report()
        problems = []
        if len(rig.extra) != extra:
            problems.append(f'estimates published for it: {rig.extra[extra:]}')
        if rig.drops(bad.reason) != dropped_before + 1:
            problems.append(f"'dropped {bad.reason}' went {dropped_before:g} -> "
                            f'{rig.drops(bad.reason):g}, expected +1')
        if rig.node.pipeline.resets.total():
            problems.append(f'the estimate was reset: {dict(rig.node.pipeline.resets)}')
            rig.node.pipeline.resets.clear()
            rig.converge()
        if after_v > before_v * 1.01 + 1e-9 or after_q > before_q * 1.01 + 1e-9:
            problems.append(f'error grew: velocity {before_v:.3g} -> {after_v:.3g} rad/s, '
                            f'position {before_q:.3g} -> {after_q:.3g} rad')
        if problems:
            failures.append(f'{bad.kind}: {"; ".join(problems)}')
    rig.check_outputs_finite()
    assert rig.spinner._thread.is_alive()
    assert not failures, '\n'.join(failures)


def test_usable_oddities_are_not_dropped(observer_rig):
    """Joints in another order, extra joints (even NaN ones), velocity given: all used."""
    rig = observer_rig
    before_q, before_v = rig.errors(WINDOW)
    drops = sum(rig.node.pipeline.drops.values())
    variants = [
        lambda n, q, e, s: joint_state(n[::-1], q[::-1], s, effort=e[::-1]),
        lambda n, q, e, s: joint_state([*n, 'gripper'], [*q, NAN], s, effort=[*e, INF]),
        lambda n, q, e, s: joint_state(n, q, s, velocity=[NAN, 0.0], effort=e),
        lambda n, q, e, s: joint_state(['extra', *n], [0.0, *q], s, effort=[5.0, *e]),
    ]
    for variant in variants * 5:
        names, q, effort, stamp = rig.next_good()
        rig.skip()
        rig.last_stamp = stamp
        rig.publisher.publish(variant(names, q, effort, stamp))
        wait_until(lambda s=stamp: any(stamp_of(m) == s for _, m in rig.estimates.since(rig.seen)),
                   TIMEOUT, 'the estimate of a variant')
        rig.seen = len(rig.estimates)
    after_q, after_v = rig.errors(WINDOW)
    assert sum(rig.node.pipeline.drops.values()) == drops
    assert after_v <= before_v * 1.01 + 1e-9
    assert after_q <= before_q * 1.01 + 1e-9
    rig.check_outputs_finite()


def test_huge_effort_is_dropped_and_does_not_wreck_the_estimate(observer_rig):
    rig = observer_rig
    before_q, before_v = rig.errors(WINDOW)
    drops = rig.node.pipeline.drops['effort_out_of_range']
    names, q, _, stamp = rig.next_good()
    rig.publisher.publish(joint_state(names, q, stamp, effort=[1e300, 0.0]))
    rig.skip()
    rig.last_stamp = stamp
    after_q, after_v = rig.errors(WINDOW)
    assert rig.node.pipeline.drops['effort_out_of_range'] == drops + 1
    assert after_v <= before_v * 1.01 + 1e-9
    assert after_q <= before_q * 1.01 + 1e-9


def test_observer_node_survives_a_gap_its_kalman_filter_refuses(ros):
    """A stiff joint (damping 1e3 1/s), euler: a 50 ms gap is beyond dt < 2 / damping.

    The estimator refuses that step (EstimatorError): the node counts it and lives on.
    Regression: ObserverPipeline.process let the estimator's ModelError escape into the
    subscription callback, which ended the node (fixed in core/stream/pipeline.py).
    """
    params = {**OBSERVER, 'joints': ['stiff_j'], 'damping': [1e3], 'discretization': 'euler'}
    rig = ObserverRig(ros, params)
    for step_ms in (0, 1, 1, 50, 1, 1, 1, 1):
        stamp = rig.last_stamp + step_ms * PERIOD_NS if rig.last_stamp else rig.base
        rig.last_stamp = stamp
        rig.publisher.publish(joint_state(['stiff_j'], [0.1], stamp, effort=[0.0]))
    wait_until(lambda: rig.node.pipeline.drops['estimator_error'] >= 1
               and len(rig.estimates) >= 5, TIMEOUT, 'estimates after the refused step')
    assert rig.node.pipeline.resets['estimator_error'] == 1
    assert rig.spinner._thread.is_alive()
    rig.check_outputs_finite()


# -- the controller on bad estimates ------------------------------------------------------------
CONTROLLER_JOINTS = ('bm_c1', 'bm_c2')
CONTROLLER = {'joints': list(CONTROLLER_JOINTS), 'feedback_gain': [3.0, 2.0],
              'effort_min': [-10.0], 'effort_max': [10.0], 'rate': 1000.0,
              'estimate_timeout': 0.25}
# long enough that a fresh estimate is never stale by the time this busy process delivers it
TIMEOUT_NS = 250_000_000
SLACK_NS = 100_000_000  # the watchdog's period (10 ms) + the controller thread's scheduling


class ControllerRig:
    """An in-process controller fed estimates by hand, its commands tapped."""

    def __init__(self, ros: Any) -> None:
        self.node = ros.start(ControllerNode, CONTROLLER)
        probe = ros.probe('bad_estimates_probe')
        self.clock = probe.get_clock()
        self.publisher = probe.create_publisher(JointState, 'joint_states_estimated', 10)
        self.commands = Tap(probe, Float64MultiArray, 'effort_commands')
        wait_until(lambda: self.publisher.get_subscription_count() and self.commands.connected(),
                   TIMEOUT, 'the controller to connect')

    def now(self) -> int:
        return self.clock.now().nanoseconds

    def estimate(self, *, names=CONTROLLER_JOINTS, position=(0.5, -0.3), velocity=(0.1, 0.2),
                 stamp: int | None = None) -> int:
        """Publish an estimate (stamp: now by default); returns the send time (ns)."""
        sent = self.now()
        self.publisher.publish(joint_state(names, position, sent if stamp is None else stamp,
                                           velocity=velocity))
        return sent

    def good(self) -> int:
        """A fresh good estimate; wait for its non-zero torque; the index just after that."""
        count = len(self.commands)
        self.estimate()
        wait_until(lambda: any(any(m.data) for _, m in self.commands.since(count)), TIMEOUT,
                   'a non-zero command from a good estimate')
        return next(i + 1 for i in range(count, len(self.commands))
                    if any(self.commands.messages[i][1].data))

    def next_command(self, after: int) -> tuple[int, list[float]]:
        """Wait for the first command after the first ``after`` ones."""
        wait_until(lambda: len(self.commands) > after, TIMEOUT, 'a command')
        t, msg = self.commands.messages[after]
        return t, list(msg.data)


def _all_commands_finite_within_limits(rig: ControllerRig) -> None:
    for _, msg in rig.commands.messages:
        assert len(msg.data) == 2
        assert all_finite(msg.data), msg.data
        assert all(-10.0 <= u <= 10.0 for u in msg.data), msg.data


IMMEDIATE = {  # a command computed from these must be zero, the very next one
    'nan_position': {'position': (NAN, -0.3)},
    'nan_velocity': {'velocity': (0.1, NAN)},
    'plus_inf_position': {'position': (INF, -0.3)},
    'minus_inf_velocity': {'velocity': (-INF, 0.2)},
    'overflowing_position': {'position': (1e308, 1e308)},  # -K x overflows to -inf
    'stale_stamp': {'stamp': lambda now: now - NS_PER_S},
    'stamp_just_over_the_timeout': {'stamp': lambda now: now - TIMEOUT_NS - 50_000_000},
    'future_stamp': {'stamp': lambda now: now + NS_PER_S},
    'zero_stamp': {'stamp': lambda _now: 0},
}


@pytest.mark.parametrize('kind', list(IMMEDIATE))
def test_controller_gives_zero_torque_for_a_bad_estimate(ros, kind):
    rig = ControllerRig(ros)
    rig.good()
    spec = dict(IMMEDIATE[kind])
    if 'stamp' in spec:
        spec['stamp'] = spec['stamp'](rig.now())
    count = len(rig.commands)
    rig.estimate(**spec)
    _, first = rig.next_command(count)
    assert first == [0.0, 0.0], f'{kind}: the command answering it is {first}'
    # and it stays zero (the watchdog repeats it) until a good estimate comes
    end = rig.now() + 2 * TIMEOUT_NS
    wait_until(lambda: rig.commands.messages[-1][0] > end, TIMEOUT,
               'a watchdog command two timeouts later')
    assert all(m.data.tolist() == [0.0, 0.0] for _, m in rig.commands.since(count))
    rig.good()
    _all_commands_finite_within_limits(rig)


IGNORED = {  # estimates the controller cannot use: it keeps the last good one till the watchdog
    'missing_joint': {'names': CONTROLLER_JOINTS[:1], 'position': (0.5,), 'velocity': (0.1,)},
    'unknown_joints': {'names': ('other1', 'other2')},
    'joint_named_twice': {'names': (CONTROLLER_JOINTS[0], CONTROLLER_JOINTS[0])},
    'position_shorter_than_names': {'position': (0.5,)},
    'velocity_missing': {'velocity': ()},
    'empty': {'names': (), 'position': (), 'velocity': ()},
}


@pytest.mark.parametrize('kind', list(IGNORED))
def test_controller_ignores_an_unusable_estimate_and_its_watchdog_zeroes_the_torque(ros, kind):
    rig = ControllerRig(ros)
    count = rig.good()  # the commands after the good one's answer
    last_good_stamp = rig.node.stamp
    end = last_good_stamp + 3 * TIMEOUT_NS

    def bad_estimate_then_watchdog_passed_end():  # only bad estimates, one per command
        n = len(rig.commands)
        rig.estimate(**IGNORED[kind])
        wait_until(lambda: len(rig.commands) > n, TIMEOUT, 'the next (watchdog) command')
        return rig.commands.messages[-1][0] > end

    wait_until(bad_estimate_then_watchdog_passed_end, TIMEOUT, 'three timeouts of bad estimates')
    later = rig.commands.since(count)
    assert later, 'no command at all after the estimates became unusable'
    late_non_zero = [(t - last_good_stamp) / 1e6 for t, m in later
                     if any(m.data) and t > last_good_stamp + TIMEOUT_NS + SLACK_NS]
    assert not late_non_zero, f'non-zero torque {late_non_zero} ms after the last good estimate'
    zeros = [t for t, m in later if not any(m.data)]
    assert zeros, 'the watchdog never sent zero torque'
    assert zeros[0] - last_good_stamp <= TIMEOUT_NS + SLACK_NS
    rig.good()
    _all_commands_finite_within_limits(rig)
