"""A bag's JointState stream smoothed (core/smoothing/rts.py), written as MCAP, CSV and a PNG.

:func:`smooth_bag` reads the robot's JointState topic (:mod:`.streams`), takes the observer
config ``tune`` identifies from it
(:func:`~joint_observer.offline.long_default.model_free_default`, as a no-config
``joint-observer replay`` does) or a params file's, and smooths every joint
with the Kalman filter that config builds: its model, noise, discretization and reset
covariance, its ``timeout`` splitting the segments.

Outputs (:func:`write_bag`, :func:`write_csv`, :func:`plot_smoothed`):

- ``<topic>_smoothed``: ``sensor_msgs/JointState``, the measurement's stamp, ``position`` =
  smoothed q, ``velocity`` = smoothed qdot, ``effort`` empty; ``frame_id`` names the
  segment (``segment 2: gap``).
- ``<topic>_smoothed_std``: ``sensor_msgs/JointState`` of the same stamps whose
  ``position`` and ``velocity`` are the standard deviations of q and qdot (rad, rad/s):
  a JointState, so any JointState tool plots it beside the estimate, field for field.
- with 3 states, ``<topic>_smoothed_acceleration`` and ``<topic>_smoothed_acceleration_std``:
  ``trajectory_msgs/JointTrajectory`` with one point whose ``accelerations`` are qddot and
  its std (rad/s^2), the type the observer's 3-state acceleration output uses.
- CSV: ``stamp_ns``, ``segment``, then per joint every state and its std.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from joint_observer.bags.bulk import (
    encode_joint_states,
    encode_joint_trajectory_points,
)
from joint_observer.core.errors import BagError
from joint_observer.core.estimators.kalman import Kalman
from joint_observer.core.smoothing.rts import Smoothed, smooth
from joint_observer.core.state import ACCELERATION, POSITION, VELOCITY
from joint_observer.core.stream.messages import reads_effort
from joint_observer.core.units import NS_PER_S
from joint_observer.offline.estimate_files import Encode, write_sliced, write_table
from joint_observer.offline.replay import JOINT_STATE, JOINT_TRAJECTORY
from joint_observer.offline.streams import JointStream

if TYPE_CHECKING:
    from joint_observer.core.config import ObserverConfig

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SmoothResult:
    """A bag's stream smoothed: the stream's topic and joints, the layout, the arrays."""

    topic: str
    joints: tuple[str, ...]
    states: tuple[str, ...]  # the layout's state names ('q', 'qdot', ...)
    log_times: NDArray[np.int64]  # the receive time of each smoothed sample's message, ns
    read: int  # JointState messages on the topic
    smoothed: Smoothed

    def segments(self) -> str:
        """How the stream was split: the number of segments by reason, the first few."""
        s = self.smoothed
        counts = {r: s.reasons.count(r) for r in dict.fromkeys(s.reasons)}
        t0 = int(s.stamps[0])
        firsts = ', '.join(f'{i}: {r} at {(int(s.stamps[k]) - t0) / NS_PER_S:.3f} s'
                           for i, (k, r) in enumerate(zip(s.starts, s.reasons, strict=True))
                           if i < 5)
        more = ', ...' if len(s.reasons) > 5 else ''
        return (f'{len(s.reasons)} segment(s), each smoothed alone '
                f'({", ".join(f"{r} {n}" for r, n in counts.items())}): {firsts}{more}')


def smooth_stream(stream: JointStream, config: ObserverConfig,
                  progress: Callable[[int, int], None] | None = None) -> SmoothResult:
    """Smooth ``stream`` with the Kalman filter of ``config`` (its joints, by name).

    The config's model, noise, discretization, ``initial_velocity_std`` and ``timeout``
    whatever its ``estimator``; the effort of ``joint_states`` with ``input_source:
    joint_states``.
    """
    missing = [j for j in config.joints if j not in stream.joints]
    if missing:
        msg = (f'{stream.topic}: the bag has no joint {", ".join(missing)} of the config '
               f'(bag joints: {", ".join(stream.joints)})')
        raise BagError(msg)
    if config.input_source == 'effort_commands':
        msg = ('smooth takes the effort of joint_states only; found input_source: '
               'effort_commands (use joint_states or none)')
        raise BagError(msg)
    columns = [stream.joints.index(j) for j in config.joints]
    effort = None
    if reads_effort(config.input_source):
        if stream.effort is None:
            msg = f'{stream.topic}: input_source joint_states, but no message has an effort'
            raise BagError(msg)
        effort = stream.effort[:, columns]
    Kalman.check(config)  # an encoder without noise: refused with the parameter's name
    kalman = Kalman.from_config(config)
    in_order = columns == list(range(len(stream.joints)))  # then no copy of the positions
    smoothed = smooth(kalman, stream.stamps, stream.position if in_order
                      else stream.position[:, columns], effort,
                      timeout_ns=round(config.timeout * NS_PER_S), progress=progress)
    return SmoothResult(topic=stream.topic, joints=config.joints, states=kalman.layout.names,
                        log_times=stream.log_times[smoothed.rows], read=stream.messages,
                        smoothed=smoothed)


def smoothed_columns(stream: JointStream, config: ObserverConfig) -> JointStream:
    """``stream`` with only the columns :func:`smooth_stream` of ``config`` reads.

    The robot's velocity always goes, the effort unless the config takes it as input. The
    bulk reader holds position, velocity and effort in one block (3, T, W), which any of
    them keeps alive: a column kept that is a view of it is copied, and the block, held by
    nothing else, freed (at 3.6 M messages x 7 joints, 200 MB a column).
    """
    def own(column: Array | None) -> Array | None:
        return column.copy() if column is not None and column.base is not None else column

    return dataclasses.replace(stream, position=own(stream.position), velocity=None,
                               effort=own(stream.effort) if reads_effort(config.input_source)
                               else None)


def _segment_labels(result: SmoothResult) -> list[str]:
    s = result.smoothed
    return [f'segment {i}: {r}' for i, r in enumerate(s.reasons)]


def write_bag(result: SmoothResult, out: str | Path, *, force: bool = False) -> None:
    """Write the smoothed states and their std as a rosbag2 MCAP bag, in bulk.

    Each sample is logged at its message's receive time, so the bag keeps the input's order
    (a stream whose stamps jump back stays in the order it was recorded); each message's
    ``frame_id`` names its segment. With 3 states the acceleration topics hold one-point
    JointTrajectory messages (positions, velocities, accelerations: the smoothed states, or
    their std), as the observer's acceleration topic.
    """
    s = result.smoothed
    base = result.topic.rstrip('/') + '_smoothed'
    labels = _segment_labels(result)
    topics: dict[str, tuple[str, Encode]] = {}
    for suffix, x in (('', s.state), ('_std', s.std)):
        def states(rows: NDArray[np.intp], label: str, x: Array = x) -> Encoded:
            return encode_joint_states(result.joints, s.stamps[rows], x[rows, :, POSITION],
                                       x[rows, :, VELOCITY], None, frame_id=label)

        def points(rows: NDArray[np.intp], label: str, x: Array = x) -> Encoded:
            return encode_joint_trajectory_points(
                result.joints, s.stamps[rows], x[rows, :, POSITION], x[rows, :, VELOCITY],
                x[rows, :, ACCELERATION], frame_id=label)

        topics[base + suffix] = (JOINT_STATE, partial(_by_segment, s.segment, labels, states))
        if len(result.states) > ACCELERATION:
            topics[f'{base}_acceleration{suffix}'] = (
                JOINT_TRAJECTORY, partial(_by_segment, s.segment, labels, points))
    write_sliced(out, topics, result.log_times, force=force)


#: a buffer of CDR messages and their offsets
Encoded = tuple[NDArray[np.uint8], NDArray[np.int64]]


def _by_segment(segment: NDArray[np.integer], labels: list[str],
                encode: Callable[[NDArray[np.intp], str], Encoded], rows: slice) -> Encoded:
    """The messages of ``rows``, each run of one segment encoded with its label, in order."""
    index = np.arange(len(segment))[rows]
    pieces = np.split(index, np.flatnonzero(np.diff(segment[index])) + 1) if len(index) else []
    buffers, offsets, start = [], [np.zeros(1, dtype=np.int64)], 0
    for piece in pieces:
        buffer, off = encode(piece, labels[int(segment[piece[0]])])
        buffers.append(buffer)
        offsets.append(off[1:] + start)
        start += len(buffer)
    buffer = np.concatenate(buffers) if buffers else np.zeros(0, dtype=np.uint8)
    return buffer, np.concatenate(offsets)


def write_csv(result: SmoothResult, out: str | Path, *, force: bool = False) -> None:
    """Write CSV: stamp (ns), segment, then per joint every state and its std."""
    s = result.smoothed
    header = ['stamp_ns', 'segment'] + [f'{j}/{name}{tail}' for j in result.joints
                                        for name in result.states for tail in ('', '_std')]
    N, n = s.state.shape[1:]
    table = np.empty((len(s.stamps), N, n, 2))
    table[..., 0], table[..., 1] = s.state, s.std
    write_table(out, header, np.column_stack([s.stamps, s.segment]),
                table.reshape(len(s.stamps), -1), force=force)


def plot_smoothed(result: SmoothResult, path: str | Path) -> Path:
    """A PNG: per joint, the filter's and the smoothed velocity with the smoothed +-2 std band."""
    from joint_observer.offline.plotting import COLOURS, _velocity_limits, plt

    path = Path(path)
    s = result.smoothed
    t = (s.stamps - s.stamps[0]) / NS_PER_S
    N = len(result.joints)
    fig, axes = plt.subplots(N, 1, sharex=True, figsize=(10, 2.2 + 2.2 * N), dpi=100,
                             squeeze=False)
    bins = _bins(len(t))
    for j, (ax, name) in enumerate(zip(axes[:, 0], result.joints, strict=True)):
        c = COLOURS[j % len(COLOURS)]
        v, sd = s.state[:, j, VELOCITY], s.std[:, j, VELOCITY]
        ax.plot(*_envelope(t, s.filtered_velocity[:, j], bins), color='0.6', lw=0.8,
                label='filter qdot_hat')
        tb, low = _envelope(t, v - 2 * sd, bins, np.fmin)
        high = _envelope(t, v + 2 * sd, bins, np.fmax)[1]
        ax.fill_between(tb, low, high, color=c, alpha=0.25, lw=0, label='smoothed +-2 std')
        ax.plot(*_envelope(t, v, bins), color=c, lw=1.0, label='smoothed qdot')
        limits = _velocity_limits(v, s.filtered_velocity[:, j])
        if limits is not None:
            ax.set_ylim(*limits)
        for k in s.starts[1:]:
            ax.axvline(t[k], color='k', lw=0.6, ls=':')
        ax.set_ylabel(f'{name}\nvelocity (rad/s)')
        ax.grid(visible=True, alpha=0.3)
        ax.legend(loc='upper right', fontsize='small', ncol=3)
    axes[-1, 0].set_xlabel('time (s)')
    fig.suptitle(f'{result.topic} smoothed (RTS): {result.segments()}', fontsize='small')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format='png')
    plt.close(fig)
    return path


#: a curve of more samples than PLOT_POINTS is drawn as its envelope over PLOT_POINTS / 2
#: bins (each bin's least and greatest value, in time order): the PNG's 1000 pixels across
#: show the same, where 3.6 M points a curve took matplotlib 40 s and 3 GB
PLOT_POINTS = 4000


def _bins(T: int) -> NDArray[np.intp] | None:
    """The first sample of each of PLOT_POINTS / 2 bins, None for a curve drawn whole."""
    if T <= PLOT_POINTS:
        return None
    return np.linspace(0, T, PLOT_POINTS // 2, endpoint=False).astype(np.intp)


def _envelope(t: Array, y: Array, bins: NDArray[np.intp] | None,
              reduce: np.ufunc | None = None) -> tuple[Array, Array]:
    """(t, y) to draw: whole, or per bin its least and greatest y at the bin's first t.

    ``reduce`` (np.fmin or np.fmax): that one value per bin instead, for a band's edge.
    NaN is skipped (a bin of NaN only stays NaN: a gap in the curve).
    """
    if bins is None:
        return t, y
    if reduce is not None:
        return t[bins], reduce.reduceat(y, bins)
    low, high = np.fmin.reduceat(y, bins), np.fmax.reduceat(y, bins)
    return np.repeat(t[bins], 2), np.column_stack([low, high]).ravel()


def truth_figures(bag: str | Path, result: SmoothResult, *, by_index: bool = False,
                  ends: float = 1.0) -> str:
    """Velocity RMSE of the smoothed and the filtered estimate against ``<topic>_true``.

    Per joint, over the stamps the truth has, leaving out ``ends`` s (at most a tenth of
    the stream) at each end, where the smoother has data on one side only. Empty if the
    bag has no truth.
    """
    from joint_observer.offline.figures import has_truth, load_run

    if not has_truth(bag, result.topic):  # the bag is not read just to find none
        return ''
    truth = load_run(bag, result.joints, topic=result.topic, by_index=by_index,
                     roles=('true',)).true
    s = result.smoothed
    ends = min(ends, 0.1 * (int(s.stamps[-1]) - int(s.stamps[0])) / NS_PER_S)
    inner = (s.stamps >= s.stamps[0] + ends * NS_PER_S) & (s.stamps <= s.stamps[-1]
                                                            - ends * NS_PER_S)
    if len(truth.stamp) < 2 or not inner.any():
        return ''
    order = np.argsort(truth.stamp, kind='stable')
    at = np.clip(np.searchsorted(truth.stamp[order], s.stamps), 0, len(order) - 1)
    matched = inner & (truth.stamp[order][at] == s.stamps)
    if not matched.any():
        return ''
    true_v = truth.velocity[order][at][matched]
    lines = [(f'velocity RMSE against {result.topic}_true ({int(matched.sum())} stamps, '
              f'{ends:g} s left out at each end):')]
    for j, name in enumerate(result.joints):
        smoothed, filtered = (float(np.sqrt(np.nanmean((v[matched, j] - true_v[:, j]) ** 2)))
                              for v in (s.velocity, s.filtered_velocity))
        lines.append(f'  {name}: smoothed {smoothed:.4g} rad/s, filter {filtered:.4g} rad/s '
                     f'(smoothed / filter {smoothed / filtered:.3f})')
    return '\n'.join(lines)
