"""Property tests (hypothesis) of the core: nothing non-finite gets out, nothing crashes or hangs.

- Estimators built from random observer parameters (through the core config, as the nodes
  build them), fed random periodic dt patterns, positions and efforts: a refused config
  names the parameter; the first sample (after a reset too) is never refused; a later
  refusal is one of the estimator's documented guards, of its class, with its message,
  where the guard's condition (computed here from the config, :class:`Guards`) holds, and
  a step beyond an euler stability limit must be refused; every other estimate, state
  and covariance, is finite. After a refusal the estimator is reset, as the pipeline does.
- The message adapter (``MessageReader`` and ``ObserverPipeline.process``) fed
  JointState-like SimpleNamespace messages of random contents (names, lengths,
  NaN/inf/huge values, stamps): never raises, never hands the estimator a non-finite or
  non-increasing sample, never returns a non-finite estimate.
- Regression examples for the bugs these found.

Profiles: a short one in the default suite (:data:`SHORT_EXAMPLES` examples, derandomized
so CI is reproducible) and a long one under the ``slow`` marker
(``JOINT_OBSERVER_FUZZ_EXAMPLES`` examples each, default :data:`LONG_EXAMPLES`, random).
Every example has a deadline, so a hang fails.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable
from datetime import timedelta
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from joint_observer.core.config import make_estimator, parse_observer
from joint_observer.core.errors import ConfigError, JointObserverError, ModelError
from joint_observer.core.estimators import GROWTH_LIMIT, EstimatorError, dt_key
from joint_observer.core.linear.design import white_acceleration_noise
from joint_observer.core.linear.system import discretize_process_noise
from joint_observer.core.stream.messages import MessageReader
from joint_observer.core.stream.pipeline import DROP_REASONS, RESET_REASONS, ObserverPipeline
from joint_observer.core.units import NS_PER_S

# numpy's overflow warnings are what these tests are about: the outcome is asserted instead
pytestmark = pytest.mark.filterwarnings('ignore::RuntimeWarning')

SHORT_EXAMPLES = 200
LONG_EXAMPLES = int(os.environ.get('JOINT_OBSERVER_FUZZ_EXAMPLES', '20000'))
# deadlines: an example takes ~50 ms; these catch a hang, not a loaded machine
SHORT = settings(max_examples=SHORT_EXAMPLES, deadline=timedelta(seconds=20), derandomize=True,
                 database=None, suppress_health_check=[HealthCheck.too_slow])
LONG = settings(max_examples=LONG_EXAMPLES, deadline=timedelta(seconds=60),
                suppress_health_check=[HealthCheck.too_slow])
MAX_POSITION = 1e4  # rad: the observer's default max_position
MAX_EFFORT = 1e6  # N m: the efforts fed to the estimators directly (the pipeline has no bound)

#: one joint of the lesson's damped model (its damping is what these cases vary)
ONE_JOINT = {'joints': ['j'], 'model': 'damped_joint'}


# -- estimators from random configurations -------------------------------------------------------
def _floats(low: float, high: float) -> st.SearchStrategy[float]:
    return st.floats(low, high, allow_nan=False, allow_infinity=False)


@st.composite
def observer_params(draw: Any) -> dict[str, Any]:
    """Raw observer parameters: mostly valid, some refused by the config (that is tested too)."""
    n = draw(st.integers(1, 3))
    estimator = draw(st.sampled_from(['kalman', 'luenberger', 'finite_difference']))
    raw: dict[str, Any] = {
        'joints': [f'j{i}' for i in range(n)],
        'model': 'damped_joint',
        'estimator': estimator,
        'discretization': draw(st.sampled_from(['zoh', 'euler'])),
        'rate': draw(st.sampled_from([1.0, 100.0, 1000.0, 100000.0]) | _floats(1.0, 1e5)),
        'damping': draw(st.lists(_floats(0.0, 1e3), min_size=1, max_size=n)),
        'gain': draw(st.lists(_floats(1e-3, 1e3), min_size=1, max_size=n)),
        'encoder_noise': [draw(_floats(0.0, 10.0))],
        'process_noise': [draw(_floats(0.0, 1e6))],
        'counts_per_revolution': [draw(st.sampled_from([0, 0, 4096, 2 ** 20]))],
        'kalman_steady_state': draw(st.booleans()),
        'initial_velocity_std': draw(_floats(1e-6, 1e3)),
    }
    raw['timeout'] = max(0.1, 2.0 / raw['rate'])  # s: the config wants >= the sample period
    if estimator == 'luenberger':
        if draw(st.booleans()):
            raw['observer_poles'] = sorted(draw(st.lists(_floats(-5e3, -1e-2), min_size=2,
                                                         max_size=2)))
        else:
            raw['observer_gain'] = draw(st.lists(_floats(-1e4, 1e4), min_size=2, max_size=2))
    return raw


def _max_dt_ns(raw: dict[str, Any]) -> int:
    """Largest dt a stream mostly uses: the timeout, or the nominal period for an euler Luenberger.

    An euler observer stable at its nominal period is stable at every shorter one (the
    eigenvalues 1 + dt lambda move towards 1 inside the unit disc); above it, it need not
    be, and must then refuse the step (:class:`Guards`, and
    :func:`test_euler_luenberger_beyond_its_nominal_period_is_refused`): some streams go up
    to the timeout to check that.
    """
    timeout_ns = int(raw['timeout'] * NS_PER_S)
    if raw['estimator'] == 'luenberger' and raw['discretization'] == 'euler':
        return max(1, min(timeout_ns, int(NS_PER_S / raw['rate'])))
    return timeout_ns


@st.composite
def streams(draw: Any, raw: dict[str, Any]) -> tuple[list[int], list[Any], list[Any]]:
    """A periodic stream: dt pattern (ns), positions (rad or None) and efforts (N m), cycled."""
    n = len(raw['joints'])
    longest = _max_dt_ns(raw) if draw(st.booleans()) else int(raw['timeout'] * NS_PER_S)
    dts = draw(st.lists(st.integers(1, longest), min_size=1, max_size=6))
    position = st.lists(_floats(-MAX_POSITION, MAX_POSITION), min_size=n, max_size=n)
    positions = draw(st.lists(position | st.none() if draw(st.booleans()) else position,
                              min_size=1, max_size=12))
    efforts = draw(st.lists(st.lists(_floats(-MAX_EFFORT, MAX_EFFORT), min_size=n, max_size=n)
                            | st.none(), min_size=1, max_size=12))
    return dts, positions, efforts


#: a dt within this (relative) of a guard's boundary may be refused or not: rounding decides
BOUNDARY_RTOL = 1e-9
#: process noise this small against the encoder's (Qd[0, 0] / R over the dt) puts the
#: steady-state filter's poles within ~1e-6 of the unit circle (on it at Qd = 0): the DARE
#: has no stabilizing solution, or none that scipy finds (failures seen up to 5e-18)
NEGLIGIBLE_NOISE = 1e-12
#: an encoder variance R (rad^2) this small is below scipy's DARE's absolute tolerances: it
#: fails with Qd / R of 1e2 to 1e55 (seen up to R = 5e-41; sigma 1e-125 was drawn)
TINY_VARIANCE = 1e-30
#: a zoh observer whose slowest pole decays by less than this over a dt is marginal there:
#: its F (Ackermann's formula on Ad, conditioned like 1 / dt) has a computed spectral radius
#: within ~2e-8 of the exact exp(p dt), which can then round to 1 (e.g. poles -1, -1/64 at
#: dt = 101 ns, radius 1 - 1.6e-9, refused as unstable)
ZOH_RESOLUTION = 1e-6


class Guards:
    """The refusals an estimator documents, each with its condition computed from the config.

    - kalman, euler (core.estimators._check_euler_limit): a dt with damping dt > 2, beyond
      which the euler model of the stable joint diverges. Such a step must be refused,
      predict-only or not: it is the refusal instead of the divergence.
    - kalman, steady state (core.design.steady_state_kalman): no stabilizing DARE, at the
      first step after a reset that has a measurement (the only step that solves one: later
      ones fall back to the propagated P), where the process noise is negligible against
      the encoder's or the encoder variance is tiny (NEGLIGIBLE_NOISE, TINY_VARIANCE).
    - luenberger (Luenberger._discretization_in_use): a dt at which the error dynamics F(dt)
      have spectral radius >= 1, eigenvalues 1 + dt p (euler: beyond its limit, must be
      refused) or exp(p dt) (zoh: only where the slowest pole p decays by less than
      ZOH_RESOLUTION over dt, to rounding).
    - luenberger (Luenberger._guard): an error amplified more than GROWTH_LIMIT times, where
      a product F(dt_k) ... F(dt_j) of the steps since the reset exceeds GROWTH_LIMIT.

    finite_difference documents none: it must take every step of a fuzz stream.
    """

    def __init__(self, config: Any, estimator: Any) -> None:
        v = config.values
        self.estimator = estimator
        self.kind, self.discretization = v['estimator'], v['discretization']
        self.steady_state = bool(v['kalman_steady_state'])
        self.config = config
        self.A = np.stack([m.A for m in config.models])
        self.damping = float(np.max(config.damping))
        if self.kind == 'luenberger':  # continuous observer poles eig(A - L C), C = [1, 0]
            self.poles = np.linalg.eigvals(self.A - config.L[:, :, None] * np.eye(1, 2)[None])
        self._matrices: dict[int, Any] = {}  # F per dt key (ns)
        self._required: dict[int, str | None] = {}  # per dt (ns)
        self._degenerate: dict[float, bool] = {}  # per dt (s)

    @staticmethod
    def dt(dt_ns: int) -> float:
        """The dt (s) the estimators discretize at for a step of dt_ns."""
        return dt_key(dt_ns) / NS_PER_S

    def observer_radius(self, dt: float) -> float:
        """Spectral radius of the Luenberger error dynamics at dt, from its continuous poles."""
        if self.discretization == 'euler':
            return float(np.abs(1.0 + dt * self.poles).max())
        return float(np.exp(self.poles.real.max() * dt))

    def required(self, dt_ns: int) -> str | None:
        """The message (regex) of the refusal a step of dt_ns must give; None: it need not."""
        if dt_ns not in self._required:
            self._required[dt_ns] = self._required_at(dt_ns)
        return self._required[dt_ns]

    def _required_at(self, dt_ns: int) -> str | None:
        dt, shown = self.dt(dt_ns), re.escape(f'{self.dt(dt_ns):g}')
        if (self.kind == 'kalman' and self.discretization == 'euler'
                and self.damping * dt > 2.0 * (1.0 + BOUNDARY_RTOL)):
            return rf'^the euler model of joint group \d+ is unstable at dt = {shown} s'
        if (self.kind == 'luenberger' and self.discretization == 'euler'
                and self.observer_radius(dt) > 1.0 + BOUNDARY_RTOL):
            return rf'^the euler observer is unstable at dt = {shown} s: spectral radius'
        return None

    def accepted(self, error: Exception, dts: list[int], measured: bool) -> str | None:
        """The guard that refused the last of ``dts`` (the steps since the reset), or None.

        The error must be of the guard's own class, with its message, and the guard's
        condition must hold.
        """
        dt, shown = self.dt(dts[-1]), re.escape(f'{self.dt(dts[-1]):g}')
        guards: tuple[tuple[str, type, str, Callable[[re.Match[str]], bool]], ...] = (
            ('the euler limit of the Kalman model', EstimatorError,
             rf'^the euler model of joint group \d+ is unstable at dt = {shown} s',
             lambda _: (self.kind == 'kalman' and self.discretization == 'euler'
                        and self.damping * dt > 2.0 * (1.0 - BOUNDARY_RTOL))),
            ('no stabilizing DARE (negligible noise)', ModelError,
             (r'^kalman: the Riccati (equation has no stabilizing solution|solution at dt = '
              rf'{shown} s is not stabilizing)'),
             lambda _: (self.kind == 'kalman' and self.steady_state and len(dts) == 1
                        and measured and self._degenerate_dare(dt))),
            ('the observer unstable at this dt', EstimatorError,
             (rf'^the {self.discretization} observer is unstable at dt = {shown} s: spectral '
              'radius'),
             lambda _: (self.kind == 'luenberger'
                        and self.observer_radius(dt) >= 1.0 - (
                            BOUNDARY_RTOL if self.discretization == 'euler'
                            else ZOH_RESOLUTION))),
            ("the observer's error growth", EstimatorError,
             (rf'^the {self.discretization} observer may have amplified its error '
              r'(?P<growth>\S+)x since its last reset under this sequence of dts'),
             # the figure has 3 significant digits: 100.002 is '100x'
             lambda match: (self.kind == 'luenberger' and float(match['growth']) >= GROWTH_LIMIT
                            and self._amplified(dts))),
        )
        for name, kind, pattern, holds in guards:
            match = re.search(pattern, str(error))
            if type(error) is kind and match and holds(match):
                return name
        return None

    def _degenerate_dare(self, dt: float) -> bool:
        """Whether some joint's Qd[0, 0] over dt is negligible against its R, or R is tiny."""
        if dt not in self._degenerate:
            R = self.config.noise.R
            Qd = [discretize_process_noise(A, white_acceleration_noise(q), dt)[0, 0]
                  for A, q in zip(self.A, self.config.process_noise, strict=True)]
            self._degenerate[dt] = bool(np.any(np.asarray(Qd) / R < NEGLIGIBLE_NOISE)
                                        or np.any(R < TINY_VARIANCE))
        return self._degenerate[dt]

    def _amplified(self, dts: list[int]) -> bool:
        """Whether some product F(dt_k) ... F(dt_j), j <= k the last, passes GROWTH_LIMIT."""
        product = None
        for dt_ns in reversed(dts):
            key = dt_key(dt_ns)
            if key not in self._matrices:
                self._matrices[key] = self.estimator.error_matrix(key / NS_PER_S)
            F = self._matrices[key]
            product = F if product is None else product @ F
            norm = np.sqrt(np.einsum('nab,nab->n', product, product)).max()
            if norm > GROWTH_LIMIT * (1.0 - BOUNDARY_RTOL):  # Frobenius, as the guard's
                return True
        return False


def _parse_or_refuse(raw: dict[str, Any]) -> Any:
    """The config, or None when it is refused with a ConfigError that names the parameter."""
    try:
        return parse_observer(raw)
    except ConfigError as exc:
        message = str(exc)
    assert "parameter '" in message, f'a refusal must name the parameter: {message}'
    return None


def _start(estimator: Any, stamp: int, position: Any, raw: dict[str, Any]) -> None:
    """The first sample (after a reset too) initializes: it is never refused."""
    try:
        estimate = estimator.update(stamp, position, None)
    except JointObserverError as error:
        pytest.fail(f'the first sample {position} was refused: {error!r}; config {raw}')
    assert estimate.state[:, 0].tolist() == list(position), estimate.state.tolist()
    assert not np.any(estimate.state[:, 1:]), estimate.state.tolist()


def _where(k: int, since_reset: list[int], position: Any, raw: dict[str, Any],
           dts: list[int]) -> str:
    return (f'step {k} (dt {since_reset[-1]} ns, step {len(since_reset)} since the start, '
            f'position {position}) of config {raw}, dts {dts}')


def _run_estimator(raw: dict[str, Any], data: Any, steps: int) -> None:
    """Run a stream; a refusal must be a documented guard's, and resets as the pipeline does."""
    config = _parse_or_refuse(raw)
    if config is None:
        return
    estimator = make_estimator(config)
    guards = Guards(config, estimator)
    dts, positions, efforts = data.draw(streams(raw))
    first = next((p for p in positions if p is not None), [0.0] * config.n_joints)
    stamp = 1_700_000_000 * NS_PER_S
    _start(estimator, stamp, first, raw)
    since_reset: list[int] = []  # the dts (ns) of the steps since the (re)start
    for k in range(steps):
        dt_ns = dts[k % len(dts)]
        stamp += dt_ns
        since_reset.append(dt_ns)
        position = positions[k % len(positions)]
        required = guards.required(dt_ns)
        refusal: JointObserverError | None = None
        try:
            estimate = estimator.update(stamp, position, efforts[k % len(efforts)])
        except JointObserverError as error:
            refusal = error
        if refusal is not None:
            guard = guards.accepted(refusal, since_reset, position is not None)
            assert guard is not None, (
                f'refused where no documented guard applies: {refusal!r} at '
                f'{_where(k, since_reset, position, raw, dts)}')
            assert required is None or re.search(required, str(refusal)), (
                f'refused as {guard}, not with {required!r}: {refusal!r} at '
                f'{_where(k, since_reset, position, raw, dts)}')
            estimator.reset()  # as the pipeline does: the sample starts it again
            _start(estimator, stamp, first if position is None else position, raw)
            since_reset = []
            continue
        assert required is None, (
            f'not refused (expected {required!r}) at {_where(k, since_reset, position, raw, dts)}')
        assert np.all(np.isfinite(estimate.state)), (
            f'non-finite estimate without an error: {estimate.state.tolist()} at '
            f'{_where(k, since_reset, position, raw, dts)}')
        if estimate.covariance is not None:
            assert np.all(np.isfinite(estimate.covariance)), (
                f'non-finite P without an error: {estimate.covariance.tolist()} at '
                f'{_where(k, since_reset, position, raw, dts)}')


@SHORT
@given(raw=observer_params(), data=st.data())
def test_estimators_from_random_configs_stay_finite_or_raise_their_own_error(raw, data):
    _run_estimator(raw, data, steps=200)


@pytest.mark.slow
@LONG
@given(raw=observer_params(), data=st.data())
def test_estimators_from_random_configs_stay_finite_or_raise_their_own_error_long(raw, data):
    _run_estimator(raw, data, steps=3000)


# -- the message adapter with random messages --------------------------------------------------
JOINTS = ('a', 'b')
NAMES = st.sampled_from(['a', 'b', 'c', '', 'a '])
VALUES = (st.floats(allow_nan=True, allow_infinity=True)
          | st.sampled_from([0.0, 1e300, -1e300, math.nan, math.inf, -math.inf, 1e4, 1e4 + 1e-9])
          | _floats(-10.0, 10.0))
BASE = 1_700_000_000 * NS_PER_S


@st.composite
def messages(draw: Any) -> SimpleNamespace:
    """A JointState-like message with anything in it; stamps near BASE, or anywhere."""
    names = draw(st.lists(NAMES, max_size=4))

    def array(fits: int) -> list[float]:
        size = draw(st.sampled_from([fits, fits, fits, 0, max(0, fits - 1), fits + 1]))
        return draw(st.lists(VALUES, min_size=size, max_size=size))

    stamp = draw(st.integers(-10 ** 6, 10 ** 9).map(lambda d: BASE + d)
                 | st.sampled_from([0, BASE, BASE - NS_PER_S, BASE + 3600 * NS_PER_S])
                 | st.integers(-(2 ** 63), 2 ** 63))
    sec, nanosec = divmod(stamp, NS_PER_S)
    if draw(st.booleans()):  # also malformed stamps: negative or overflowing nanoseconds
        nanosec = draw(st.integers(-(2 ** 31), 2 ** 32))
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec)),
                           name=names, position=array(len(names)), velocity=array(len(names)),
                           effort=array(len(names)))


@st.composite
def pipeline_params(draw: Any) -> dict[str, Any]:
    return {
        'joints': list(JOINTS),
        'model': 'damped_joint',
        'damping': draw(st.sampled_from([[0.5], [0.0], [1e3], [1e6]])),  # stiff: no Kalman gain
        'estimator': draw(st.sampled_from(['kalman', 'luenberger', 'finite_difference'])),
        'discretization': draw(st.sampled_from(['zoh', 'euler'])),
        'kalman_steady_state': draw(st.booleans()),
        'input_source': draw(st.sampled_from(['joint_states', 'effort_commands', 'none'])),
        'timeout': draw(st.sampled_from([0.1, 1e-3, 10.0])),
        'max_future': draw(st.sampled_from([1.0, 0.0])),
    }


class CheckedEstimator:
    """Wraps an estimator: every sample it is handed must be finite, shaped and increasing."""

    def __init__(self, inner: Any, n: int) -> None:
        self.inner = inner
        self.n = n

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def update(self, stamp: int, position: Any, effort: Any = None) -> Any:
        q = np.asarray(position, dtype=np.float64)
        assert q.shape == (self.n,), f'position {q} reached it'
        assert np.all(np.isfinite(q)), f'position {q} reached it'
        assert np.all(np.abs(q) <= MAX_POSITION), f'out-of-range position {q} reached it'
        if effort is not None:
            u = np.asarray(effort, dtype=np.float64)
            assert u.shape == (self.n,), f'effort {u} reached it'
            assert np.all(np.isfinite(u)), f'effort {u} reached it'
        assert self.inner.stamp is None or stamp > self.inner.stamp, 'stamp not increasing'
        return self.inner.update(stamp, position, effort)

    def reset(self, *args: Any, **kwargs: Any) -> None:
        self.inner.reset(*args, **kwargs)


def _run_pipeline(params: dict[str, Any], data: Any) -> None:
    config = _parse_or_refuse(params)
    if config is None:
        return
    pipeline = ObserverPipeline(config)
    pipeline.estimator = CheckedEstimator(pipeline.estimator, len(JOINTS))  # type: ignore[assignment]
    good = 0
    for _ in range(data.draw(st.integers(1, 30))):
        if data.draw(st.booleans()):  # a good sample in between the bad ones
            good += 1
            stamp = BASE + good * 1_000_000
            msg = SimpleNamespace(
                header=SimpleNamespace(stamp=SimpleNamespace(sec=stamp // NS_PER_S,
                                                             nanosec=stamp % NS_PER_S)),
                name=list(JOINTS), position=[0.1 * good, -0.1], velocity=[], effort=[0.5, 0.0])
        else:
            msg = data.draw(messages())
        now = data.draw(st.none() | st.just(BASE + NS_PER_S))
        command = data.draw(st.none() | st.lists(VALUES, min_size=0, max_size=3).map(np.array))
        estimate = pipeline.process(msg, now, command)
        if estimate is not None:
            assert np.all(np.isfinite(estimate.state)), estimate.state
            assert np.all(np.isfinite(estimate.effort)), estimate.effort
            if estimate.covariance is not None:
                assert np.all(np.isfinite(estimate.covariance))
    assert set(pipeline.drops) <= set(DROP_REASONS), dict(pipeline.drops)
    assert set(pipeline.resets) <= set(RESET_REASONS), dict(pipeline.resets)


@SHORT
@given(params=pipeline_params(), data=st.data())
def test_pipeline_with_random_messages_never_crashes_nor_lets_non_finite_through(params, data):
    _run_pipeline(params, data)


@pytest.mark.slow
@LONG
@given(params=pipeline_params(), data=st.data())
def test_pipeline_with_random_messages_never_crashes_nor_lets_non_finite_through_long(
        params, data):
    _run_pipeline(params, data)


@SHORT
@given(msg=messages(), now=st.none() | st.integers(-(2 ** 63), 2 ** 63))
def test_message_reader_returns_a_finite_sample_or_a_known_reason(msg, now):
    reader = MessageReader(JOINTS, max_position=MAX_POSITION, max_future=1.0, use_effort=True)
    sample = reader.read(msg, now)
    if isinstance(sample, str):
        assert sample in DROP_REASONS
        return
    assert sample.position.shape == (len(JOINTS),)
    assert np.all(np.isfinite(sample.position))
    assert np.all(np.abs(sample.position) <= MAX_POSITION)
    assert sample.effort is None or np.all(np.isfinite(sample.effort))
    assert sample.stamp != 0


# -- regression examples of what the fuzzing and the node tests found ----------------------------
def _msg(stamp: int, position: list[float], effort: list[float] | None = None) -> SimpleNamespace:
    return SimpleNamespace(
        header=SimpleNamespace(stamp=SimpleNamespace(sec=stamp // NS_PER_S,
                                                     nanosec=stamp % NS_PER_S)),
        name=['j'], position=position, velocity=[], effort=effort or [])


def _ramp_pipeline(**params: Any) -> tuple[ObserverPipeline, int]:
    """A pipeline that has tracked q = 0.5 t for 1 s at 1 kHz; returns it and the next index."""
    pipeline = ObserverPipeline(parse_observer(ONE_JOINT | {'damping': [0.0], **params}))
    for k in range(1000):
        pipeline.process(_msg(BASE + k * 1_000_000, [0.5e-3 * k]))
    return pipeline, 1000


@pytest.mark.parametrize('effort', [math.inf, -math.inf, math.nan])
def test_message_reader_without_an_effort_bound_refuses_a_non_finite_effort(effort):
    reader = MessageReader(JOINTS, max_position=MAX_POSITION, max_future=1.0, use_effort=True)
    msg = SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=1, nanosec=0)),
                          name=['a', 'c', 'b'], position=[0.0, 0.0, 0.0], velocity=[],
                          effort=[0.0, 0.0, effort])
    assert reader.read(msg) == 'non_finite_effort'


def test_a_lone_stamp_from_the_far_past_is_dropped_not_a_reset():
    """One stale message (10 s old) must not reset the estimate nor produce an estimate."""
    pipeline, k = _ramp_pipeline()
    assert pipeline.process(_msg(BASE - 10 * NS_PER_S, [0.0])) is None
    assert pipeline.drops['stamp_not_increasing'] == 1
    estimate = pipeline.process(_msg(BASE + k * 1_000_000, [0.5e-3 * k]))
    assert not pipeline.resets
    assert estimate is not None
    assert abs(estimate.velocity[0] - 0.5) < 1e-3


def test_a_real_jump_back_in_time_resets_on_the_second_sample():
    pipeline, _ = _ramp_pipeline()
    back = BASE - 10 * NS_PER_S
    assert pipeline.process(_msg(back, [0.0])) is None  # not yet believed
    assert pipeline.process(_msg(back + 1_000_000, [0.0])) is not None  # confirmed
    assert pipeline.resets['time_jump_backward'] == 1
    assert pipeline.drops['stamp_not_increasing'] == 1


def test_interleaved_stale_messages_never_reset_the_estimate():
    pipeline, k = _ramp_pipeline()
    for i in range(50):  # a replay of old messages mixed into the live stream
        pipeline.process(_msg(BASE - 10 * NS_PER_S + i * 1_000_000, [0.0]))
        assert pipeline.process(_msg(BASE + (k + i) * 1_000_000, [0.5e-3 * (k + i)])) is not None
    assert not pipeline.resets
    assert pipeline.drops['stamp_not_increasing'] == 50


@pytest.mark.parametrize('damping', [1e3, 1e4, 1e6])
def test_pipeline_survives_an_estimator_that_cannot_step_this_dt(damping):
    """A Kalman gain that cannot be designed for a dt must cost a sample, not the node.

    With a stiffly damped joint the DARE (or Qd) fails for a 50 ms gap in the samples:
    estimator.update raises ModelError, which escaped process() into the node's callback.
    """
    pipeline = ObserverPipeline(parse_observer(ONE_JOINT | {'damping': [damping],
                                                'discretization': 'zoh'}))
    t = BASE
    for step_ms in (0, 1, 1, 50, 100, 1, 1, 1):
        t += step_ms * 1_000_000
        pipeline.process(_msg(t, [0.1], [0.0]))  # must not raise
    assert pipeline.process(_msg(t + 1_000_000, [0.1], [0.0])) is not None
    assert set(pipeline.drops) <= {'non_finite_estimate'}


@pytest.mark.parametrize('dt_ns', [2_500_000, 3_000_000])
def test_euler_luenberger_beyond_its_nominal_period_is_refused(dt_ns):
    # stable at 1 kHz (eigenvalues 1 + dt p = 0, -0.1), not at 400 Hz (-1.5, -1.75) nor when
    # two samples in three are dropped (-2, -2.3): the step is refused before x moves
    config = parse_observer(ONE_JOINT | {'estimator': 'luenberger',
                             'discretization': 'euler', 'observer_poles': [-1000.0, -1100.0]})
    estimator = make_estimator(config)
    estimator.update(BASE, [0.1])
    radius = 1100.0 * dt_ns / NS_PER_S - 1.0
    with pytest.raises(EstimatorError, match=(
            rf'^the euler observer is unstable at dt = {dt_ns / NS_PER_S:g} s: spectral radius '
            rf'{radius:.6f} >= 1')):
        estimator.update(BASE + dt_ns, [0.1])
    assert estimator.x.tolist() == [[0.1, 0.0]]


def test_unstable_zoh_observer_is_refused_with_a_config_error():
    with pytest.raises(ConfigError, match="parameter 'observer_gain'"):
        parse_observer(ONE_JOINT | {'estimator': 'luenberger', 'discretization': 'zoh',
                        'observer_gain': [-1e6, 1.0]})


@pytest.mark.parametrize('steady_state', [True, False])
def test_kalman_of_a_stiffly_damped_joint_at_a_long_dt_stays_finite(steady_state):
    # zoh has no dt limit and the noise is not negligible: no step may be refused
    config = parse_observer(ONE_JOINT | {'estimator': 'kalman', 'discretization': 'zoh',
                             'damping': [939.0], 'encoder_noise': [1.0], 'process_noise': [1.0],
                             'kalman_steady_state': steady_state})
    estimator = make_estimator(config)  # e.g. a 10 Hz joint_states: dt within the 0.1 s timeout
    stamp = BASE
    estimator.update(stamp, [0.0])
    for _ in range(60):
        stamp += 99_999_913
        estimate = estimator.update(stamp, [0.0], [1.0])
        assert np.all(np.abs(estimate.state) < 1e3), estimate.state.tolist()
        assert np.all(np.isfinite(estimate.covariance)), estimate.covariance.tolist()
    # the velocity forgets itself within a step (exp(-d dt) = exp(-94)): the model's b u / d
    assert estimate.velocity[0] == pytest.approx(1.0 / 939.0, rel=1e-3)


def test_steady_state_kalman_with_predict_only_steps_stays_finite():
    # found by the long fuzz: the fixed gains of two dts, switched, grew the error 1.26x a
    # step; the filter now propagates P across irregular steps (core/estimators.py Kalman)
    config = parse_observer(ONE_JOINT | {'estimator': 'kalman', 'discretization': 'zoh',
                             'damping': [0.0], 'encoder_noise': [0.0],
                             'process_noise': [87295.0], 'counts_per_revolution': [2 ** 20]})
    estimator = make_estimator(config)
    stamp = BASE
    estimator.update(stamp, [0.0])
    for k in range(300):
        stamp += (256_056, 1, 152_224)[k % 3]
        estimate = estimator.update(stamp, (None, [0.0], [1.0])[k % 3])
        assert np.all(np.abs(estimate.state) < 1e6), estimate.state.tolist()


JITTER = ONE_JOINT | {'estimator': 'luenberger', 'discretization': 'zoh',
          'damping': [0.0], 'observer_poles': [-200.0, -200.0]}


def test_zoh_luenberger_with_fast_poles_under_dt_jitter_is_refused_before_it_grows():
    # found by the long fuzz: every F(dt) is stable, but alternating 1 ms and 50 ms grows
    # the error 1.14x a step; the observer's growth guard refuses the step first
    estimator = make_estimator(parse_observer(JITTER))
    stamp = BASE
    estimator.update(stamp, [0.0])
    largest, error = 0.0, None
    for k in range(400):
        stamp += (1_000_000, 50_000_000)[k % 2]
        try:
            estimate = estimator.update(stamp, [float(k % 2)])
        except EstimatorError as refused:
            error = str(refused)
            break
        largest = max(largest, float(np.abs(estimate.state).max()))
    assert error is not None
    assert 'amplified its error' in error
    assert largest < 1e3  # the error, from ~1 rad, grew at most GROWTH_LIMIT = 100 times


@pytest.mark.parametrize('dt_ns', [1_000_000, 2_500_000, 50_000_000])
def test_zoh_luenberger_with_fast_poles_at_any_one_rate_is_not_refused(dt_ns):
    # the guard must not trip on a regular stream, at the nominal rate or another
    estimator = make_estimator(parse_observer(JITTER))
    for k in range(2000):
        estimate = estimator.update(BASE + k * dt_ns, [0.3 * math.sin(0.01 * k)])
    assert np.all(np.abs(estimate.state) < 10.0)


def test_pipeline_resets_a_growing_luenberger_and_publishes_nothing_large():
    pipeline = ObserverPipeline(parse_observer(JITTER))
    stamp, published = BASE, []
    for k in range(400):
        stamp += (1_000_000, 50_000_000)[k % 2]
        estimate = pipeline.process(_msg(stamp, [float(k % 2)]))
        if estimate is not None:
            published.append(float(np.abs(estimate.state).max()))
    assert pipeline.drops['estimator_error'] >= 1
    assert pipeline.resets['estimator_error'] == pipeline.drops['estimator_error']
    assert published
    assert max(published) < 1e3


def test_kalman_with_propagated_covariance_of_a_stiff_joint_stays_finite():
    # found by the long fuzz: Van Loan's expm overflowed to a NaN Qd (566 1/s at 0.67 s);
    # discretize_process_noise now scales and squares
    config = parse_observer(ONE_JOINT | {'estimator': 'kalman', 'discretization': 'zoh',
                             'damping': [566.0], 'encoder_noise': [1.0], 'process_noise': [105.0],
                             'kalman_steady_state': False, 'rate': 1.0, 'timeout': 2.0})
    estimator = make_estimator(config)
    estimator.update(BASE, [0.0])
    estimate = estimator.update(BASE + 669_079_897, [0.0])
    assert np.all(np.isfinite(estimate.state))
    assert np.all(np.isfinite(estimate.covariance))
    assert estimate.covariance[0, 1, 1] > 0.0


@pytest.mark.parametrize('steady_state', [True, False])
@pytest.mark.parametrize('position', [[0.0], None])
def test_euler_kalman_beyond_the_euler_limit_is_refused(position, steady_state):
    # found by the long fuzz: at dt > 2 / damping the euler model of the stable joint is
    # unstable (Ad[1, 1] = 1 - d dt = -72.5 here) and x overflowed in 143 steps; a
    # predict-only step through it diverges too, as it must: it is refused the same way
    config = parse_observer(ONE_JOINT | {'estimator': 'kalman', 'discretization': 'euler',
                             'damping': [735.0], 'encoder_noise': [1.0], 'process_noise': [296.0],
                             'kalman_steady_state': steady_state, 'rate': 1.0, 'timeout': 2.0})
    estimator = make_estimator(config)
    estimator.update(BASE, [0.0])
    estimator.update(BASE + 1_000_000, [0.0], [1.0])  # 1 ms < 2 / 735 s: stable
    before = estimator.x.copy(), estimator.P.copy()
    with pytest.raises(EstimatorError, match=(
            r'^the euler model of joint group 0 is unstable at dt = 0\.1 s: .* '
            r'\|1 \+ lambda dt\| = 72\.5 > 1 \(dt must be < 2 / \|lambda\| = 0\.00272109 s\)')):
        estimator.update(BASE + 101_000_000, position, [1.0])
    assert np.array_equal(estimator.x, before[0])
    assert np.array_equal(estimator.P, before[1])


@pytest.mark.xfail(strict=True, raises=EstimatorError, reason=(
    'package bug: the growth guard (Frobenius norm of the product of F, in mixed rad and '
    'rad/s units) passes GROWTH_LIMIT on a regular stream at the rate the config accepted, '
    'though F^k decays; the Luenberger docstring says a regular stream never trips it'))
def test_luenberger_accepted_at_its_rate_takes_a_regular_stream_at_that_rate():
    # poles at -300 1/s at 1 kHz: |F|_F = 67.2, |F^2|_F = 99.5, |F^3|_F = 111 > 100, the
    # third step refused (in the pipeline every fourth sample a reset; with the guard off,
    # the estimate is 0.5 rad/s exactly)
    config = parse_observer(ONE_JOINT | {'estimator': 'luenberger', 'damping': [0.0],
                             'observer_poles': [-300.0, -300.0]})
    estimator = make_estimator(config)
    for k in range(2000):  # a ramp at 0.5 rad/s, sampled at the nominal 1 kHz
        estimate = estimator.update(BASE + k * 1_000_000, [0.5e-3 * k])
    assert estimate.velocity[0] == pytest.approx(0.5, rel=1e-6)
