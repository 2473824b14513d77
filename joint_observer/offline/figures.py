"""The figures of a recorded run: the estimate against truth, finite differences and theory.

No ROS here: the input is the messages of a bag (rosbags-deserialized ``JointState`` on
``joint_states``, ``joint_states_true``, ``joint_states_estimated``; ``Float64MultiArray``
on ``effort_commands``), or plain arrays in a :class:`RunData`.

Alignment is by header stamp: the simulator stamps the encoder reading and the truth of
the same instant alike, and the observer stamps its estimate with the measurement's
stamp, so estimate k, measurement k and truth k share one stamp (ns). Per joint:

- velocity RMSE of the estimate, ``sqrt(mean((qdot_hat - qdot)^2))`` (rad/s);
- velocity RMSE of finite differences of the encoder on the same samples,
  ``(y[k] - y[k-1]) / (t[k] - t[k-1])``, and the lesson's theory for it,
  ``sqrt(Var) = sqrt(2 sigma^2 / Ts^2) = sqrt(2) sigma / Ts``;
- position RMSE of the estimate and of the raw encoder (rad);
- the regulation error, RMS of ``q - q_ref`` over the last half of the run (rad);

and for the run: the estimate rate (Hz) and the measurements with no estimate (drops).
The first ``transient`` seconds after the first estimate are left out of every figure.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.errors import JointObserverError
from joint_observer.core.stream.messages import JointIndex, JointStateLike, Readings, stamp_ns
from joint_observer.core.units import NS_PER_S

if TYPE_CHECKING:
    from joint_observer.bags.bulk import JointStateArrays, RawMessages
    from joint_observer.core.plant.control import Reference

Array = NDArray[np.float64]
Stamps = NDArray[np.int64]
TOPICS = {'measured': 'joint_states', 'true': 'joint_states_true',
          'estimated': 'joint_states_estimated', 'commands': 'effort_commands'}


class CommandLike(Protocol):
    """What is read of a std_msgs/Float64MultiArray."""

    data: Sequence[float]


class BagMessageLike(Protocol):
    """What is read of a bag message: topic, log time (ns) and the deserialized message."""

    @property
    def topic(self) -> str:
        """Topic name."""

    @property
    def log_time(self) -> int:
        """Log (receive) time, ns."""

    @property
    def msg(self) -> object:
        """The deserialized message."""


class EvaluationError(JointObserverError):
    """A run cannot be evaluated: a topic is empty, or no sample is left after the transient."""


@dataclass(frozen=True)
class Series:
    """Samples of N joints in stamp order.

    ``stamp`` (M,) ns; ``position`` (M, N) rad, ``velocity`` (M, N) rad/s and ``effort``
    (M, N) N m, NaN where a message did not carry the field.
    """

    stamp: Stamps
    position: Array
    velocity: Array
    effort: Array

    @classmethod
    def empty(cls, n: int) -> Series:
        """A series with no samples for n joints."""
        z = np.zeros((0, n))
        return cls(np.zeros(0, dtype=np.int64), z, z.copy(), z.copy())

    def __len__(self) -> int:
        """Number of samples."""
        return int(self.stamp.shape[0])


@dataclass(frozen=True)
class RunData:
    """A run as arrays: what was measured, the truth, the estimate and the commands.

    ``commands`` are stamped with their log (receive) time, since Float64MultiArray has
    no header; its ``effort`` holds the commanded torques in joint order.
    """

    joints: tuple[str, ...]
    measured: Series
    true: Series
    estimated: Series
    commands: Series

    @property
    def t0(self) -> int:
        """The earliest stamp of the run (ns), the origin of plotted time."""
        firsts = [int(s.stamp[0]) for s in (self.measured, self.true, self.estimated) if len(s)]
        return min(firsts) if firsts else 0


# -- from messages --------------------------------------------------------------------------------
def joint_values(values: Readings, idx: NDArray[np.intp], n: int) -> Array:
    """A JointState field in joint order (``idx``: where each joint sits); NaN if too short."""
    a = np.asarray(values, dtype=np.float64)
    return a[idx] if a.shape[0] > int(idx.max()) else np.full(n, np.nan)


class _SeriesBuilder:
    def __init__(self, index: JointIndex) -> None:
        self.index = index
        self.rows: list[tuple[int, Array, Array, Array]] = []

    def add_joint_state(self, msg: JointStateLike) -> None:
        idx = self.index.lookup(self.index.names(msg.name, len(msg.position)))
        if isinstance(idx, str):
            return
        n = len(self.index.joints)
        self.rows.append((stamp_ns(msg.header.stamp), joint_values(msg.position, idx, n),
                          joint_values(msg.velocity, idx, n), joint_values(msg.effort, idx, n)))

    def add_command(self, log_time: int, msg: CommandLike) -> None:
        n = len(self.index.joints)
        data = np.asarray(msg.data, dtype=np.float64)
        effort = data[:n] if data.shape[0] >= n else np.full(n, np.nan)
        nan = np.full(n, np.nan)
        self.rows.append((log_time, nan, nan, effort))

    def build(self) -> Series:
        n = len(self.index.joints)
        if not self.rows:
            return Series.empty(n)
        self.rows.sort(key=lambda r: r[0])
        stamp = np.array([r[0] for r in self.rows], dtype=np.int64)
        fields = (np.array([r[i] for r in self.rows]).reshape(-1, n) for i in (1, 2, 3))
        return Series(stamp, *fields)


def run_topics(topic: str = TOPICS['measured']) -> dict[str, str]:
    """The contract topics of a run measured on ``topic``: its ``_true`` and ``_estimated``."""
    base = topic.lstrip('/')
    return {'measured': base, 'true': f'{base}_true', 'estimated': f'{base}_estimated',
            'commands': TOPICS['commands']}


def has_truth(bag: str | Path, topic: str = TOPICS['measured']) -> bool:
    """Whether the bag holds the ground truth of ``topic`` (``<topic>_true``; a robot's: none)."""
    from joint_observer.bags import listed_topics

    truth = run_topics(topic)['true']
    return any(t.lstrip('/') == truth for t in listed_topics(bag))


def run_data(messages: Iterable[BagMessageLike], joints: Iterable[str] | None = None, *,
             topic: str = TOPICS['measured'], by_index: bool = False) -> RunData:
    """Arrays of a run from bag messages (objects with ``topic``, ``log_time``, ``msg``).

    Joints are matched by name (default: those of the first estimate, else of the first
    measurement), or ``by_index``; topics are the contract ones of ``topic``
    (:func:`run_topics`), relative or absolute.
    """
    topics = run_topics(topic)
    by_topic: dict[str, list[BagMessageLike]] = {key: [] for key in topics}
    names = {f'/{t}': key for key, t in topics.items()} | {t: key for key, t in topics.items()}
    for m in messages:
        key = names.get(m.topic)
        if key is not None:
            by_topic[key].append(m)
    if joints is None:
        first = by_topic['estimated'] or by_topic['measured']
        if not first:
            msg = 'no joint_states_estimated or joint_states message: nothing to evaluate'
            raise EvaluationError(msg)
        joints = tuple(first[0].msg.name)  # type: ignore[attr-defined]
    index = JointIndex(tuple(joints), by_index=by_index)
    series = {}
    for key, items in by_topic.items():
        builder = _SeriesBuilder(index)
        for m in items:
            if key == 'commands':
                builder.add_command(int(m.log_time), m.msg)  # type: ignore[arg-type]
            else:
                builder.add_joint_state(m.msg)  # type: ignore[arg-type]
        series[key] = builder.build()
    return RunData(tuple(joints), **series)


def load_run(bag: str | Path, joints: Iterable[str] | None = None, *,
             topic: str = TOPICS['measured'], by_index: bool = False,
             roles: Iterable[str] | None = None) -> RunData:
    """Arrays of the run recorded in a bag: the contract topics of ``topic`` it has.

    Only those topics are read (another topic's type need not be known), and of them only
    the ``roles`` of :func:`run_topics` asked for (default: all), each read in bulk
    (:mod:`joint_observer.bags.bulk`): the :class:`RunData` :func:`run_data` makes of the
    same messages. A message whose CDR does not decode is left out; of a truncated bag,
    the messages up to the last complete one. ``bag`` may be an open
    :class:`~joint_observer.bags.source.BagSource`: what was read of it is not read again.
    """
    from joint_observer.bags import listed_topics
    from joint_observer.bags.bulk import read_joint_state_arrays, read_raw_messages

    topics = run_topics(topic)
    keys = list(topics if roles is None else roles)
    present = listed_topics(bag)
    of_role = {key: [t for t in present if t.lstrip('/') == topics[key]] for key in keys}
    if joints is None:
        first = next((read_joint_state_arrays(bag, t)[0] for key in ('estimated', 'measured')
                      for t in of_role.get(key, ()) if present[t].count), None)
        names = None if first is None else next(
            (first.name_sets[i] for i in first.name_index[first.error == 0][:1].tolist()), None)
        if names is None:
            msg = 'no joint_states_estimated or joint_states message: nothing to evaluate'
            raise EvaluationError(msg)
        joints = names
    index = JointIndex(tuple(joints), by_index=by_index)
    n = len(index.joints)
    series = {key: Series.empty(n) for key in topics}
    for key in keys:
        if key == 'commands':
            parts = [_commands(read_raw_messages(bag, t)[0], n) for t in of_role[key]]
        else:
            parts = [joint_state_series(read_joint_state_arrays(bag, t)[0], index)
                     for t in of_role[key]]
        series[key] = _merged(parts, n)
    return RunData(tuple(joints), **series)


def joint_state_series(arrays: JointStateArrays, index: JointIndex) -> Series:
    """The messages of a JointState topic read in bulk as a :class:`Series` of ``index``'s joints.

    As :func:`run_data` takes each message: matched by name (or by index), a field too
    short for the joints NaN, a name list that does not hold them left out, and sorted by
    stamp (stable); a message that did not decode is left out too.
    """
    from joint_observer.offline.streams import field_in_order

    n = len(index.joints)
    ok = arrays.error == 0
    groups: list[tuple[NDArray[np.intp], NDArray[np.intp]]] = []
    for s, names in enumerate(arrays.name_sets):
        in_set = ok & (arrays.name_index == s)
        if not in_set.any():
            continue
        lengths = (np.unique(arrays.position_length[in_set]).tolist()
                   if index.by_index and not names else [-1])
        for length in lengths:
            rows = np.flatnonzero(in_set if length < 0
                                  else in_set & (arrays.position_length == length))
            idx = index.lookup(index.names(names, max(length, 0)))
            if not isinstance(idx, str):
                groups.append((rows, idx))
    if not groups:
        return Series.empty(n)
    rows = np.sort(np.concatenate([g[0] for g in groups]))
    order = np.empty((len(rows), n), dtype=np.intp)
    for members, idx in groups:
        order[np.searchsorted(rows, members)] = idx
    fields = [field_in_order(values, lengths, rows, order) for values, lengths in (
        (arrays.position, arrays.position_length), (arrays.velocity, arrays.velocity_length),
        (arrays.effort, arrays.effort_length))]
    stamp = arrays.stamp[rows]
    by_stamp = np.argsort(stamp, kind='stable')
    return Series(stamp[by_stamp], *(f[by_stamp] for f in fields))


def _commands(raw: RawMessages, n: int) -> Series:
    """Float64MultiArray messages (their CDR) as the commanded efforts of ``n`` joints.

    Stamped with their log time; NaN where a message holds fewer than ``n`` values; one
    whose CDR does not decode is left out.
    """
    offsets = np.asarray(raw.offsets, dtype=np.int64)
    buffer = np.asarray(raw.buffer, dtype=np.uint8)
    log_time = np.asarray(raw.log_times, dtype=np.int64)
    data = _uniform_data(buffer, offsets)
    if data is None:
        decoded = [_decoded(buffer[a:b].tobytes())
                   for a, b in zip(offsets[:-1].tolist(), offsets[1:].tolist(), strict=True)]
        keep = np.array([d is not None for d in decoded], dtype=bool)
        log_time = log_time[keep]
        effort = np.array([d[:n] if d.shape[0] >= n else np.full(n, np.nan)
                           for d in decoded if d is not None]).reshape(-1, n)
    else:
        effort = data[:, :n] if data.shape[1] >= n else np.full((len(data), n), np.nan)
    order = np.argsort(log_time, kind='stable')
    nan = np.full(effort.shape, np.nan)
    return Series(log_time[order], nan, nan.copy(), np.ascontiguousarray(effort[order]))


def _decoded(message: bytes) -> Array | None:
    """The data of a Float64MultiArray's CDR, None if it does not decode."""
    from joint_observer import cdr

    try:
        return cdr.decode_float64_multi_array(message)
    except cdr.CdrError:
        return None


def _uniform_data(buffer: NDArray[np.uint8], offsets: NDArray[np.int64]) -> Array | None:
    """The ``data`` (T, C) of little-endian Float64MultiArrays that differ only in it.

    None unless every message has the first's size and its bytes before the data (the
    layout), the data being its last 8 C bytes: the usual stream of one controller.
    """
    from joint_observer import cdr

    sizes = np.diff(offsets)
    if not len(sizes) or np.any(sizes != sizes[0]) or offsets[0] != 0:
        return None
    size = int(sizes[0])
    rows = buffer[:offsets[-1]].reshape(len(sizes), size)
    try:
        first = cdr.decode_float64_multi_array(rows[0].tobytes())
    except cdr.CdrError:
        return None
    start = size - 8 * len(first)
    if size < 2 or rows[0, 1] != 1 or start < 8 or np.any(rows[:, :start] != rows[0, :start]):
        return None
    data = np.ascontiguousarray(rows[:, start:]).view('<f8').astype(np.float64)
    if data[0].tobytes() != first.tobytes():
        return None
    return data


def _merged(parts: Sequence[Series], n: int) -> Series:
    """The series of a role's topics as one (a bag may have its topic relative and absolute)."""
    if not parts:
        return Series.empty(n)
    if len(parts) == 1:
        return parts[0]
    stamp = np.concatenate([p.stamp for p in parts])
    order = np.argsort(stamp, kind='stable')
    return Series(stamp[order], *(np.concatenate([getattr(p, f) for p in parts])[order]
                                  for f in ('position', 'velocity', 'effort')))


# -- figures --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class JointFigures:
    """The figures of one joint; units rad/s (velocity), rad (position)."""

    name: str
    velocity_rmse: float
    fd_velocity_rmse: float
    fd_theory: float
    position_rmse: float
    encoder_position_rmse: float
    regulation_rms: float


@dataclass(frozen=True)
class Evaluation:
    """The figures of a run and the window they were taken over."""

    joints: tuple[JointFigures, ...]
    transient: float           # s left out after the first estimate
    window: tuple[float, float]  # s, from the first estimate
    samples: int               # samples with estimate, truth and a finite difference
    regulation_window: tuple[float, float]
    estimate_rate: float       # Hz
    measurements: int          # from the first to the last estimate
    drops: int                 # of those, without an estimate
    sigma: Array = field(repr=False)
    Ts: float = 0.0
    controlled: bool = True    # the run has effort commands: its regulation is a figure


def rms(x: Array) -> float:
    """Root mean square along axis 0 (NaN for no samples)."""
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else math.nan


def finite_difference(series: Series) -> tuple[Stamps, Array]:
    """Stamps (from the 2nd) and ``(y[k] - y[k-1]) / (t[k] - t[k-1])`` (rad/s) of positions.

    Over the samples with every position finite and a stamp newer than every earlier one:
    a duplicated or out-of-order stamp is left out, as the observer drops it (differencing
    it would divide by zero or a negative dt). After a jump back in time, which the observer
    answers with a reset, everything is left out until the stamps pass the old ones again.
    """
    finite = np.flatnonzero(np.all(np.isfinite(series.position), axis=1))
    stamps = series.stamp[finite]
    before = np.maximum.accumulate(np.concatenate(([np.iinfo(np.int64).min], stamps[:-1])))
    used = finite[stamps > before]
    stamp, position = series.stamp[used], series.position[used]
    dt = np.diff(stamp).astype(np.float64) / NS_PER_S
    return stamp[1:], np.diff(position, axis=0) / dt[:, None]


def unique_stamps(stamps: Stamps) -> Stamps:
    """``np.unique`` of int64 stamps, by sorting (numpy 2.4 hashes them: 100x slower on ns)."""
    s = np.sort(stamps)
    return s[np.concatenate(([True], s[1:] != s[:-1]))] if len(s) else s


def isin_stamps(stamps: Stamps, among: Stamps) -> NDArray[np.bool_]:
    """``np.isin(stamps, among)`` for int64 stamps, by sorting (see :func:`unique_stamps`)."""
    known = unique_stamps(among)
    if not len(known):
        return np.zeros(len(stamps), dtype=bool)
    at = np.minimum(np.searchsorted(known, stamps), len(known) - 1)
    return np.asarray(known[at] == stamps)


def _common(*stamps: Stamps) -> tuple[Stamps, list[NDArray[np.intp]]]:
    """The stamps all series share, and where each series has them."""
    common = unique_stamps(stamps[0])
    for s in stamps[1:]:
        common = common[isin_stamps(common, s)]
    return common, [np.searchsorted(s, common) for s in stamps]


def reference_positions(reference: Reference | None, stamps: Stamps, t_start: int, n: int
                        ) -> Array:
    """q_ref (M, N) rad at ``stamps``, time from ``t_start`` (ns); zeros without a reference."""
    if reference is None:
        return np.zeros((stamps.shape[0], n))
    if reference.kind == 'constant':
        return np.broadcast_to(reference.offset, (stamps.shape[0], n)).copy()
    t = (stamps - t_start) / NS_PER_S
    return np.array([reference.at(float(tk))[0][:, 0] for tk in t]).reshape(-1, n)


def evaluate(data: RunData, *, sigma: Iterable[float] | float, Ts: float,
             reference: Reference | None = None, transient: float = 1.0) -> Evaluation:
    """The figures of a run (see the module docstring).

    Args:
        data: the run.
        sigma: encoder noise standard deviation per joint (rad), for the theory.
        Ts: encoder sample period (s), for the theory.
        reference: the controller's reference; time runs from the first command
            (else the first estimate). None regulates to 0 rad.
        transient: seconds after the first estimate left out of every figure.

    Raises:
        EvaluationError: no estimate, no truth, or no common sample after the transient.

    """
    n = len(data.joints)
    for key in ('measured', 'true', 'estimated'):
        if len(getattr(data, key)) < 2:
            msg = (f'{TOPICS[key]} has {len(getattr(data, key))} samples of joints {data.joints}; '
                   'expected at least 2')
            raise EvaluationError(msg)
    est, true, meas = data.estimated, data.true, data.measured
    start = int(est.stamp[0])
    after = start + round(transient * NS_PER_S)
    fd_stamp, fd_velocity = finite_difference(meas)
    stamps, (ie, it, im, iv) = _common(est.stamp, true.stamp, meas.stamp, fd_stamp)
    keep = stamps >= after
    stamps, ie, it, im, iv = stamps[keep], ie[keep], it[keep], im[keep], iv[keep]
    if not len(stamps):
        last = (int(est.stamp[-1]) - start) / NS_PER_S
        msg = (f'no sample with estimate, truth and encoder after the {transient:g} s transient '
               f'(estimates span {last:.2f} s); record longer or shorten the transient')
        raise EvaluationError(msg)
    v_true, q_true = true.velocity[it], true.position[it]
    err_v, err_fd = est.velocity[ie] - v_true, fd_velocity[iv] - v_true
    err_q, err_y = est.position[ie] - q_true, meas.position[im] - q_true

    end = int(true.stamp[-1])
    reg_from = max(after, (start + end) // 2)
    reg = true.stamp >= reg_from
    t_ref = int(data.commands.stamp[0]) if len(data.commands) else start
    q_ref = reference_positions(reference, true.stamp[reg], t_ref, n)
    err_reg = true.position[reg] - q_ref

    sig = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (n,))
    theory = np.sqrt(2.0) * sig / Ts
    figures = tuple(JointFigures(name, rms(err_v[:, j]), rms(err_fd[:, j]), float(theory[j]),
                                 rms(err_q[:, j]), rms(err_y[:, j]), rms(err_reg[:, j]))
                    for j, name in enumerate(data.joints))

    in_window = est.stamp[est.stamp >= after]
    span = (int(in_window[-1]) - int(in_window[0])) / NS_PER_S if len(in_window) > 1 else 0.0
    rate = (len(in_window) - 1) / span if span > 0 else math.nan
    covered = meas.stamp[(meas.stamp >= start) & (meas.stamp <= est.stamp[-1])]
    drops = int(np.count_nonzero(~isin_stamps(covered, est.stamp)))

    def rel(t: int) -> float:
        return (t - start) / NS_PER_S

    return Evaluation(figures, transient, (rel(int(stamps[0])), rel(int(stamps[-1]))),
                      len(stamps), (rel(reg_from), rel(end)), rate, len(covered), drops,
                      sig.copy(), Ts, controlled=len(data.commands) > 0)


def evaluate_config(data: RunData, params_file: str | Path, *, transient: float = 1.0
                    ) -> Evaluation:
    """Evaluate with sigma and Ts from a params file's sim_joint, q_ref from its controller."""
    from joint_observer.core import config

    sim = config.load(params_file, 'sim_joint')
    sections = config.read_params_file(params_file)
    reference = None
    if any(k == 'controller' or k.endswith('/controller') for k in sections):
        reference = config.make_reference(config.load(params_file, 'controller'))  # type: ignore[arg-type]
    by_name = dict(zip(sim.joints, sim.encoder_noise, strict=True))  # type: ignore[attr-defined]
    sigma = [by_name.get(j, math.nan) for j in data.joints]
    return evaluate(data, sigma=sigma, Ts=sim.dt, reference=reference,  # type: ignore[attr-defined]
                    transient=transient)


# -- text -----------------------------------------------------------------------------------------
ROWS: tuple[tuple[str, str, str], ...] = (
    ('velocity RMSE, estimate vs true', 'rad/s', 'velocity_rmse'),
    ('velocity RMSE, finite differences vs true', 'rad/s', 'fd_velocity_rmse'),
    ('theory sqrt(2) sigma / Ts', 'rad/s', 'fd_theory'),
    ('position RMSE, estimate vs true', 'rad', 'position_rmse'),
    ('position RMSE, encoder vs true', 'rad', 'encoder_position_rmse'),
    ('regulation RMS q_true - q_ref, last half', 'rad', 'regulation_rms'),
)


def _times(ratio: float) -> str:
    """A ratio as '12x', or '1.3x' below 10."""
    return f'{ratio:.0f}x' if ratio >= 10 else f'{ratio:.1f}x'


def format_evaluation(ev: Evaluation) -> str:
    """The figures as a small table, one column per joint, with the window they cover."""
    lo, hi = ev.window
    reg_lo, reg_hi = ev.regulation_window
    regulation = (f'; regulation over {reg_lo:.2f} .. {reg_hi:.2f} s' if ev.controlled
                  else '; no effort commands: no regulation figure')
    lines = [(f'figures over t = {lo:.2f} .. {hi:.2f} s after the first estimate '
              f'({ev.samples} samples; the first {ev.transient:g} s left out as '
              f'transient{regulation})')]
    rows = ROWS if ev.controlled else tuple(r for r in ROWS if r[2] != 'regulation_rms')
    label = max(len(f'{r[0]} ({r[1]})') for r in rows)
    width = max(10, *(len(j.name) for j in ev.joints))
    lines.append(' ' * label + ''.join(f'  {j.name:>{width}}' for j in ev.joints))
    for title, unit, attr in rows:
        cells = ''.join(f'  {getattr(j, attr):>{width}.4f}' for j in ev.joints)
        lines.append(f'{f"{title} ({unit})":<{label}}{cells}')
    ratio = ', '.join(f'{j.name} {_times(j.fd_velocity_rmse / j.velocity_rmse)}'
                      for j in ev.joints if j.velocity_rmse > 0)
    lines.append(f'finite differences / estimate velocity RMSE: {ratio}')
    lines.append(f'estimate rate {ev.estimate_rate:.1f} Hz (expected {1.0 / ev.Ts:g} Hz); '
                 f'{ev.drops} of {ev.measurements} measurements without an estimate (drops)')
    return '\n'.join(lines)
