"""Did the live loop close? One definition, used by ``joint-observer demo`` and the tests.

A recorded run (its bag and its params file) is judged on two things:

1. **The commands came from the control law.** Every command the controller sends is also
   on ``effort_commands_stamped`` with its source in ``header.frame_id`` (``ok``: the law;
   ``stale``, ``no_estimate``, ``non_finite``: the watchdog's zero torque). Of the commands
   sent after the first estimate, at most :data:`MAX_WATCHDOG_SHARE` may be the watchdog's.
2. **q_true follows the nominal closed-loop response.** From the first sample a law
   command answered (the recorded true state x and estimate x_hat there), the core
   simulates the loop without noise (:func:`joint_observer.core.closed_loop.band.nominal_response`:
   the same K, observer, discretization and dt, the reference the controller used, the
   delay the design adds, and the samples a simulator behind its clock skipped, skipped
   there too with the torque held). q_true must stay within ``band = N_SIGMA sigma_q +
   the largest change a delay of up to D samples makes to the nominal response``, with
   sigma_q the steady-state std of q of the noisy 4x4 loop (the discrete Lyapunov equation,
   :func:`joint_observer.core.closed_loop.band.loop_noise_std`). D is
   :data:`FREE_RUNNING_DELAY` for the free-running graph (a command answers sample k before
   sample k+1 is taken, or
   before the one after) and 0 in lockstep, where the plant applies the command of sample k
   over [k, k+1] exactly as the lesson's lab.

Also reported, not judged: how closely q_true followed the reference the controller used,
RMS of ``q_true - q_ref`` over the last half of the judged window, beside the same figure
for the noise-free loop and the bound a run tracking as the theory says stays under: the
mean square's expected value ``nominal^2 + sigma_q^2`` plus :data:`TRACKING_SPREADS` of its
standard deviations, from the loop's autocovariance over the window
(:func:`joint_observer.core.closed_loop.band.mean_square_spread`; a short window of a slow
loop holds few independent samples, and its RMS spreads wide), computed in one pass over the
window by :func:`joint_observer.core.closed_loop.compiled_band.tracking_spread`, the nominal
loop by :func:`joint_observer.core.closed_loop.compiled_band.nominal_response`. The bag is
read once, in columns (:func:`joint_observer.offline.demo_columns.read_demo_bag`), and the
demo hands the columns it read for its figures to :func:`judge`. Also the simulator's
largest lag behind its clock (with send-time log times: the publisher's send time minus the
sample's stamp) and whether the recorder lost any sample (an estimate or answered command
whose sample is not in the bag).
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.errors import JointObserverError
from joint_observer.core.units import NS_PER_S
from joint_observer.offline.demo_columns import ESTIMATES, SAMPLES, STAMPED, TRUTH, Columns
from joint_observer.offline.figures import isin_stamps

if TYPE_CHECKING:
    from joint_observer.offline.demo_columns import DemoBag

Array = NDArray[np.float64]
#: the largest share of the commands after the first estimate that may be zero torque
MAX_WATCHDOG_SHARE = 0.01
#: half-width of the band in steady-state standard deviations of q
N_SIGMA = 5.0
#: samples of delay the free-running graph may add between an estimate and its torque
FREE_RUNNING_DELAY = 2
#: standard deviations of the mean square q_true - q_ref above its expected value that the
#: tracking bound allows
TRACKING_SPREADS = 4.0
__all__ = ['ESTIMATES', 'SAMPLES', 'STAMPED', 'TRUTH', 'Verdict', 'VerdictError', 'judge', 'write']


class VerdictError(JointObserverError):
    """A run that cannot be judged: a topic the verdict needs is missing."""


@dataclass(frozen=True)
class Verdict:
    """The judgement of a run, with the figures it rests on (JSON with :meth:`to_json`)."""

    closed: bool
    cause: str | None  # one line naming why the loop did not close; None when it did
    commands: int  # commands sent after the first estimate
    sources: dict[str, int]  # of those, by source ('ok' = the law)
    watchdog_share: float
    joints: tuple[str, ...]
    band: list[float]  # rad per joint: the largest half-width over the judged window
    noise_std: list[float]  # rad per joint, sigma_q of the loop
    max_deviation: list[float]  # rad per joint, max |q_true - q_nominal|
    outside: int  # samples outside the band, all joints
    judged_samples: int
    delay: int  # samples of delay the band allows for
    simulator_lag_max: float | None  # s; None when the log times are not send times
    recorder_missing: int  # answered stamps whose sample the bag does not hold
    nodes_cpu: dict[str, float] = field(default_factory=dict)  # % of one core, per process
    # rad per joint, RMS q_true - q_ref over the last half of the judged window, and the same
    # for the noise-free loop (the reference as the controller published it)
    tracking_rms: list[float] = field(default_factory=list)
    nominal_tracking_rms: list[float] = field(default_factory=list)
    tracking_bound: list[float] = field(default_factory=list)  # rad per joint (docstring)

    def to_json(self) -> str:
        """The verdict as a JSON document (a figure that could not be computed is null)."""
        return json.dumps(_no_nan(asdict(self)), indent=2, allow_nan=False, default=_finite)

    def lines(self) -> list[str]:
        """The figures as a few lines of text, the verdict last."""
        law = self.sources.get('ok', 0)
        others = ', '.join(f'{k} {v}' for k, v in sorted(self.sources.items()) if k != 'ok')
        extra = f'; {others}' if others else ''
        first = (f'commands after the first estimate: {self.commands}, {law} from the control '
                 f'law, {self.commands - law} from the watchdog ({self.watchdog_share:.2%}'
                 f'{extra}; at most {MAX_WATCHDOG_SHARE:.0%} allowed)')
        out = [first]
        for j, name in enumerate(self.joints):
            out.append(f'{name}: |q_true - nominal| max {self.max_deviation[j]:.2e} rad, band '
                       f'{self.band[j]:.2e} rad ({N_SIGMA:g} sigma_q = '
                       f'{N_SIGMA * self.noise_std[j]:.2e} rad + a delay of up to '
                       f'{self.delay} samples)')
        for j, name in enumerate(self.joints[:len(self.tracking_rms)]):
            out.append(f'{name}: RMS q_true - q_ref over the last half {self.tracking_rms[j]:.2e} '
                       f'rad (noise-free loop {self.nominal_tracking_rms[j]:.2e} rad; the '
                       f'theory with sigma_q: at most {self.tracking_bound[j]:.2e} rad)')
        lag = ('n/a (lockstep: the clock is the simulator)' if self.simulator_lag_max is None
               else f'{self.simulator_lag_max * 1e3:.1f} ms')
        out.append(f'simulator largest lag behind its clock: {lag}; recorder: '
                   f'{self.recorder_missing} samples missing')
        if self.nodes_cpu:
            out.append('CPU (% of one core): ' + ', '.join(
                f'{k} {v:.1f}' for k, v in self.nodes_cpu.items()))
        out.append('loop closed' if self.closed else f'loop NOT closed: {self.cause}')
        return out


def _no_nan(value: Any) -> Any:  # noqa: ANN401 - any JSON value
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _no_nan(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_no_nan(v) for v in value]
    return value


def _finite(value: object) -> object:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(type(value).__name__)


@dataclass(frozen=True)
class _Band:
    """q_true against the band: figures per joint and where it was worst."""

    noise_std: list[float]
    deviation: list[float]
    band: list[float]
    outside: int = 0
    judged: int = 0
    worst: tuple[int, int] | None = None  # (sample index from the start, joint)
    tracking: list[float] = field(default_factory=list)
    nominal_tracking: list[float] = field(default_factory=list)
    tracking_bound: list[float] = field(default_factory=list)

    @classmethod
    def none(cls, n: int) -> _Band:
        nan = [math.nan] * n
        return cls(nan, nan, nan, tracking=nan, nominal_tracking=nan, tracking_bound=nan)


def _read(bag: str | Path, joints: tuple[str, ...], columns: DemoBag | None
          ) -> tuple[dict[str, Columns], tuple[NDArray[np.int64], NDArray[np.object_]]]:
    """The judged topics of ``bag`` for ``joints``; every stamped command's log time, source."""
    from joint_observer.offline.demo_columns import read_demo_bag

    if columns is None or columns.joints != joints:
        columns = read_demo_bag(bag, joints)
    series = columns.topics
    for topic in (TRUTH, ESTIMATES):
        if len(series[topic].stamp) < 2:
            msg = (f'{topic} has {len(series[topic].stamp)} samples of joints {list(joints)}: '
                   'nothing to judge')
            raise VerdictError(msg)
    return series, columns.sources


#: array parameters holding 2 values per joint, and those that are not per joint at all
#: (the rest of the arrays hold 1 value per joint, or 1 for all)
PAIRED = ('feedback_gain', 'observer_gain', 'initial_estimate')
SHARED = ('joints', 'observer_poles', 'feedback_poles', 'output_matrix', 'faults')


def in_order(node: str, node_config: Any, joints: tuple[str, ...]) -> Any:  # noqa: ANN401
    """``node_config`` with its joints, and every per-joint array, in the order ``joints``.

    The nodes match joints by name, so each may list them in an order of its own; the
    nominal loop needs one order. Raises VerdictError for a config of other joints.
    """
    from joint_observer.core import config

    own = tuple(node_config.joints)
    if own == joints:
        return node_config
    if sorted(own) != sorted(joints):
        msg = f'{node} estimates or drives joints {list(own)}, not {list(joints)}'
        raise VerdictError(msg)
    where = [own.index(j) for j in joints]
    values = dict(node_config.values, joints=list(joints))
    n = len(joints)
    for param in config.SCHEMAS[node]:
        value = values[param.name]
        if not param.kind.endswith('_array') or param.name in SHARED:
            continue
        width = node_config.layout.n  # a gain or estimate holds one value per state
        if param.name in PAIRED and len(value) == width * n:
            values[param.name] = [v for i in where for v in value[width * i:width * (i + 1)]]
        elif param.name not in PAIRED and len(value) == n:
            values[param.name] = [value[i] for i in where]
    return config.parse(node, values)


def _band(configs: tuple[Any, Any, Any], series: dict[str, Columns], start: int,
          delay: int) -> _Band:
    """q_true from ``start`` against the nominal response and its band (module docstring)."""
    from joint_observer.core.closed_loop.band import loop_noise_std
    from joint_observer.core.closed_loop.compiled_band import nominal_response, tracking_spread

    joints = tuple(configs[1].joints)  # the series are in the observer's order
    sim, observer, controller = (in_order(node, c, joints) for node, c in
                                 zip(('sim_joint', 'observer', 'controller'), configs,
                                     strict=True))
    truth, estimates, commands = series[TRUTH], series[ESTIMATES], series[STAMPED]
    std = loop_noise_std(sim, observer, controller)
    dt_ns = round(NS_PER_S / sim.rate)
    it0 = int(np.searchsorted(truth.stamp, start))
    ie0 = int(np.searchsorted(estimates.stamp, start))
    steps = (int(truth.stamp[-1]) - start) // dt_ns + 1
    x_ref, u_ff = _reference(commands, _law(commands), start, dt_ns, steps, estimates,
                             controller)
    x0 = np.stack([truth.position[it0], truth.velocity[it0]], axis=1)
    x_hat0 = np.stack([estimates.position[ie0], estimates.velocity[ie0]], axis=1)
    # a sample no topic holds was skipped by a simulator behind its clock (or, rarely, lost
    # by the recorder on every topic): the nominal loop skips it too, its torque held
    published = np.concatenate([series[t].stamp for t in (TRUTH, SAMPLES, ESTIMATES)])
    k_published = (published[published >= start] - start) // dt_ns
    skipped = np.ones(steps, dtype=bool)
    skipped[k_published[k_published < steps]] = False
    q0 = envelope = np.zeros(0)
    for d in range(delay + 1):  # one response at a time: the envelope of the delays' changes
        q = nominal_response(sim, observer, controller, x0=x0, x_hat0=x_hat0, steps=steps,
                             delay=d, x_ref=x_ref, u_ff=u_ff, skipped=skipped).x[:, :, 0].copy()
        if d == 0:
            q0, envelope = q, np.zeros_like(q)
        else:
            np.maximum(envelope, np.abs(q - q0), out=envelope)
    width = N_SIGMA * std[None, :] + envelope
    k = (truth.stamp[it0:] - start) // dt_ns
    k = k[(k >= 0) & (k < steps)]
    q_true = truth.position[it0:it0 + len(k)]
    gap = np.abs(q_true - q0[k])
    outside = int(np.count_nonzero(gap > width[k]))
    worst = None
    if outside:
        at = np.unravel_index(int(np.argmax(gap - width[k])), gap.shape)
        worst = (int(k[at[0]]), int(at[1]))
    half = k >= k[-1] // 2 if len(k) else k.astype(bool)
    q_ref = x_ref[k[half], :, 0]
    offset = q0[k[half]] - q_ref
    r0, spread = tracking_spread(sim, observer, controller, offset)
    bound = [math.sqrt(float(np.mean(offset[:, j] ** 2)) + r0[j] + TRACKING_SPREADS * spread[j])
             for j in range(len(joints))]
    return _Band([float(v) for v in std], [float(v) for v in gap.max(axis=0)],
                 [float(v) for v in width[k].max(axis=0)], outside, len(k), worst,
                 _rms(q_true[half] - q_ref), _rms(offset), bound)


def _rms(e: Array) -> list[float]:
    """RMS per joint of the rows of ``e`` (NaN for none)."""
    if not len(e):
        return [math.nan] * e.shape[1]
    return [float(v) for v in np.sqrt(np.mean(e * e, axis=0))]


def _law(commands: Columns) -> NDArray[np.bool_]:
    """Which stamped commands came from the law and answered an estimate."""
    return (commands.frame == 'ok') & (commands.stamp > 0)


def _missing(series: dict[str, Columns]) -> int:
    """Answered stamps (estimates, commands) whose sample or truth the bag does not hold."""
    samples, truth = series[SAMPLES].stamp, series[TRUTH].stamp
    commands = series[STAMPED].stamp
    answered = np.concatenate([series[ESTIMATES].stamp, commands[commands > 0]])
    streams = [series[t].stamp for t in (SAMPLES, TRUTH, ESTIMATES) if len(series[t].stamp)]
    lo, hi = max(int(s.min()) for s in streams), min(int(s.max()) for s in streams)
    answered = answered[(answered >= lo) & (answered <= hi)]  # while all three were recorded
    return int(np.count_nonzero(~isin_stamps(answered, samples) | ~isin_stamps(answered, truth)))


def _watchdog_cause(sources: Counter[str], sent: int, timeout: float, lag: float | None
                    ) -> str:
    why = ', '.join(f'{k} {v}' for k, v in sorted(sources.items()) if k != 'ok')
    share = (sent - sources.get('ok', 0)) / sent
    cause = (f'{share:.1%} of the {sent} commands after the first estimate were the '
             f"watchdog's zero torque ({why}), more than {MAX_WATCHDOG_SHARE:.0%}")
    if 'stale' in sources:
        cause += f': estimates older than estimate_timeout {timeout:g} s'
        if lag is not None:
            cause += f', the simulator up to {lag:.3f} s behind its clock'
    elif 'no_estimate' in sources and not sources.get('ok'):
        cause += ': the controller took none of the estimates (do its joints match?)'
    return cause


def judge(bag: str | Path, params_file: str | Path, *, lockstep: bool = False,
          send_times: bool = False, nodes_cpu: dict[str, float] | None = None,
          columns: DemoBag | None = None) -> Verdict:
    """Judge the run recorded in ``bag`` with the nodes' ``params_file``.

    Args:
        bag: the run's rosbag2 bag (``joint-observer demo``'s, or any with the contract
            topics and ``effort_commands_stamped``).
        params_file: the params YAML the three nodes ran with.
        lockstep: the run was in lockstep (no delay allowed; no lag figure).
        send_times: the bag's log times are the publishers' send times (the simulator's
            lag is then measured).
        nodes_cpu: CPU per process (% of one core) to carry into the verdict.
        columns: the bag's columns for the observer's joints, if read already
            (:func:`joint_observer.offline.demo_columns.read_demo_bag`); else read here.

    Raises:
        VerdictError: the bag has no truth or estimates of the observer's joints.

    """
    from joint_observer.core import config

    configs: tuple[Any, Any, Any] = (config.load(params_file, 'sim_joint'),
                                     config.load(params_file, 'observer'),
                                     config.load(params_file, 'controller'))
    joints = configs[1].joints  # the estimated joints; the controller's may differ (a fault)
    series, (sent_at, frames) = _read(bag, tuple(joints), columns)
    truth, estimates, commands = series[TRUTH], series[ESTIMATES], series[STAMPED]

    # 1. the sources of the commands sent after the first estimate, whatever their joints
    first_estimate = int(estimates.log_time.min())
    after = frames[sent_at >= first_estimate]
    sources = Counter({str(kind): int(np.count_nonzero(after == kind))  # in the order met
                       for kind in dict.fromkeys(after.tolist())})
    sent = sources.total()
    share = (sent - sources.get('ok', 0)) / sent if sent else 1.0
    lag = None
    if send_times and not lockstep:
        lag = max(0.0, float((truth.log_time - truth.stamp).max()) / NS_PER_S)

    # 2. q_true against the nominal response from the first sample a law command answered
    delay = 0 if lockstep else FREE_RUNNING_DELAY
    start = _first_answered(commands.stamp[_law(commands)], truth.stamp, estimates.stamp)
    band = _Band.none(len(joints))
    if start is not None and share <= MAX_WATCHDOG_SHARE:  # a loop that ran its law
        band = _band(configs, series, start, delay)

    cause = None
    if not sent:
        cause = ('no command after the first estimate reached the recorder '
                 '(effort_commands_stamped is empty: is the controller running?)')
    elif share > MAX_WATCHDOG_SHARE:
        cause = _watchdog_cause(sources, sent, configs[2].estimate_timeout, lag)
    elif start is None:
        cause = 'no law command answered a sample the bag holds with its truth and estimate'
    elif band.worst is not None:
        k, j = band.worst
        cause = (f'q_true of {joints[j]} left the band around the nominal closed-loop response '
                 f'in {band.outside} of {band.judged} samples: {band.deviation[j]:.3g} rad '
                 f'from it (band {band.band[j]:.3g} rad), worst at t = '
                 f'{k * configs[0].dt:.3f} s after the loop closed')
    return Verdict(cause is None, cause, sent, dict(sources), share, tuple(joints), band.band,
                   band.noise_std, band.deviation, band.outside, band.judged, delay, lag,
                   _missing(series), dict(nodes_cpu or {}), band.tracking,
                   band.nominal_tracking, band.tracking_bound)


def _first_answered(answered: NDArray[np.int64], truth: NDArray[np.int64],
                    estimates: NDArray[np.int64]) -> int | None:
    """The first stamp a law command answered that the bag holds with truth and estimate."""
    held = answered[isin_stamps(answered, truth) & isin_stamps(answered, estimates)]
    return int(held.min()) if len(held) else None


def _reference(commands: Columns, law: NDArray[np.bool_], start: int, dt_ns: int, steps: int,
               estimates: Columns, controller: Any) -> tuple[Array, Array | None]:  # noqa: ANN401
    """x_ref (steps, N, 2) the law used at each sample (held between answers), and u_ff.

    u_ff is the torque the law added: ``u + K (x_hat - x_ref)`` of each law command, from
    the estimate it answered (exact while the torque was within its limits).
    """
    n = commands.position.shape[1]
    k = (commands.stamp[law] - start) // dt_ns
    keep = (k >= 0) & (k < steps)
    k = k[keep]
    ref = np.stack([commands.position[law][keep], commands.velocity[law][keep]], axis=2)
    x_ref = np.zeros((steps, n, 2))
    slot = np.full(steps, -1)
    slot[k] = np.arange(len(k))
    slot = np.maximum.accumulate(slot)
    x_ref[slot >= 0] = ref[slot[slot >= 0]]
    if not controller.feedforward:
        return x_ref, None
    stamps, efforts = commands.stamp[law][keep], commands.effort[law][keep]
    order = np.argsort(estimates.stamp, kind='stable')
    by_stamp = estimates.stamp[order]
    at = np.searchsorted(by_stamp, stamps, side='right') - 1  # the last estimate of the stamp
    found = (at >= 0) & (by_stamp[np.maximum(at, 0)] == stamps)
    e = order[at[found]]
    x_hat = np.stack([estimates.position[e], estimates.velocity[e]], axis=2)
    err = x_hat - ref[found]
    u_ff_at = np.zeros((len(k), n))
    u_ff_at[found] = efforts[found] + (controller.K[None, :, 0] * err[:, :, 0]
                                       + controller.K[None, :, 1] * err[:, :, 1])
    u_ff = np.zeros((steps, n))
    u_ff[slot >= 0] = u_ff_at[slot[slot >= 0]]
    return x_ref, u_ff


def write(verdict: Verdict, path: str | Path) -> Path:
    """Write ``verdict`` as JSON to ``path``; returns the path."""
    out = Path(path)
    out.write_text(verdict.to_json() + '\n', encoding='utf-8')
    return out
