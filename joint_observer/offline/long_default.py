"""The model-free default of a long log: identified on blocks spread over it, checked on the whole.

``joint-observer replay|smooth BAG`` with no ``--config`` tunes the observer from the bag
itself (:func:`joint_observer.offline.tuning.model_free`: every kinematic model identified
on every joint, the likeliest kept). On a short bag that is the whole of it. A stream of
more than :data:`SUBSET_FROM` rows (identification's own threshold for a long stream, 400
000) is identified on :data:`SUBSET_BLOCKS` blocks of :data:`BLOCK_ROWS` consecutive rows
spread evenly over it (25 000 rows: standard errors of 0.046 in ln q and 0.0046 in ln
sigma on the hour of bench/replay_scale.py, where a filter's error is flat in q to tens of
percent), the choice
of the model with them, and then **checked on the whole stream**: each joint's filter at
the subset's q and sigma over all its samples (one pass, nothing stored) must have a mean
normalized innovation squared within :data:`NIS_TOLERANCE` of 1, the value at the whole
stream's own optimum. A joint outside it (the blocks are not like the rest: the motion or
the noise changes over the log) and the whole stream is identified as a short one is.

The subset decides one more thing: a joint whose motion is its model's (the NIS of the
subset's windows, spread over the whole log, in their band: at most
:data:`ADAPT_WINDOWS_OUTSIDE` of them outside) needs neither an adapted process noise nor a
bank of filters at several (both are there to follow moves and stops), and with every joint
so the default runs one Kalman filter without ``process_noise_adaptation``: the
steady-state path of the compiled kernel. On the hour the adapting filter costs 4.7 s of
CPU against 1.5 s (it steps every message exactly), and the bank (three filters a joint)
5 to 27 us a message, 19 to 99 s for the hour (docs/BENCHMARKS.md, issue 23 point 2).
Motion that is not the model's (moves and stops) leaves most windows outside and keeps
the estimator and adaptation of the short bag's default.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from joint_observer.core.config import ObserverConfig, parse_observer, registry
from joint_observer.core.estimators.kalman import Kalman
from joint_observer.core.identification.noise import (
    SUBSET_FROM,
    Holding,
    chain_states,
    filter_sums,
)
from joint_observer.core.units import NS_PER_S
from joint_observer.offline.streams import JointStream
from joint_observer.offline.tuning import (
    POSITION_MARGIN,
    ModelChoice,
    holdings,
    model_free,
    observer_parameters,
    peak_position,
    summary,
    tune_model,
)

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import NDArray

    from joint_observer.core.identification.noise import JointTuning

#: the subset of a long stream: this many blocks of this many consecutive rows
SUBSET_BLOCKS = 10
BLOCK_ROWS = 2_500
#: the whole stream's mean NIS at the subset's q and sigma is within this of 1 per joint
NIS_TOLERANCE = 0.05
#: a joint whose subset has more of its NIS windows outside their band than this follows
#: motion that is not its model's: the default keeps process_noise_adaptation
ADAPT_WINDOWS_OUTSIDE = 0.5


@dataclass(frozen=True)
class Default:
    """The model-free default of a stream: its config, the model choice, what it came from.

    ``identified_on``: the stream the noise was identified on (the stream itself, or its
    subset); ``how``: a line on the subset and the check ('' for a whole stream).
    """

    config: ObserverConfig
    choice: ModelChoice
    identified_on: JointStream
    how: str

    def summary(self) -> str:
        """:func:`~joint_observer.offline.tuning.summary`, then the line on the subset."""
        text = summary(self.identified_on, self.choice.tunings, self.config, self.choice)
        return f'{text}\n{self.how}' if self.how else text


def model_free_default(stream: JointStream, model: str) -> Default:
    """The model-free default of ``stream`` for ``model`` (see the module docstring).

    A stream of at most SUBSET_FROM rows: :func:`model_free` of the whole stream, as it
    always was.
    """
    if stream.rows <= SUBSET_FROM:
        return Default(*model_free(stream, model), stream, '')
    sub = subset(stream)
    choice = tune_model(sub, model)
    nis = whole_nis(stream, choice.tunings, holdings(sub))
    worst = max(range(len(nis)), key=lambda j: abs(nis[j] - 1.0) if math.isfinite(nis[j])
                else -1.0, default=None)
    checked = (f'identified on {sub.rows} of its {stream.rows} rows ({SUBSET_BLOCKS} blocks '
               f'spread over the log), checked on the whole: mean NIS per joint '
               f'{_span(nis)} at their q and sigma')
    if worst is not None and not abs(nis[worst] - 1.0) <= NIS_TOLERANCE:
        return Default(*model_free(stream, model), stream,
                       f'  {checked}: {stream.joints[worst]} {nis[worst]:.3f} is beyond 1 +- '
                       f'{NIS_TOLERANCE:g}: identified on the whole log')
    params = observer_parameters(sub, choice.tunings)
    params['max_position'] = max(params['max_position'], POSITION_MARGIN * peak_position(stream))
    adapted = [t.name for t in choice.tunings if _not_its_model(t)]
    how = f'{params["estimator"]} with process_noise_adaptation for {", ".join(adapted)}'
    if not adapted:  # the single filter at the identified q: the steady state's kernel
        params['process_noise_adaptation'] = False
        params['estimator'] = Kalman.name
        how = (f'every joint its model (at most {ADAPT_WINDOWS_OUTSIDE:.0%} of its NIS windows '
               'out of band): one Kalman filter without process_noise_adaptation, the '
               'steady-state path')
    return Default(parse_observer(params), choice, sub, f'  {checked}; {how}')


def _span(values: list[float]) -> str:
    finite = [v for v in values if math.isfinite(v)]
    return f'{min(finite):.4f} to {max(finite):.4f}' if finite else 'none'


def _not_its_model(tuning: JointTuning) -> bool:
    """A moving joint whose subset's NIS windows are mostly out of band."""
    w = tuning.whiteness
    return tuning.moves and w is not None and w.nis_windows_outside > ADAPT_WINDOWS_OUTSIDE


def subset(stream: JointStream) -> JointStream:
    """SUBSET_BLOCKS blocks of BLOCK_ROWS consecutive rows of ``stream``, spread evenly."""
    starts = np.linspace(0, stream.rows - BLOCK_ROWS, SUBSET_BLOCKS).astype(np.int64)
    rows = (starts[:, None] + np.arange(BLOCK_ROWS)[None]).ravel()
    return dataclasses.replace(
        stream, stamps=stream.stamps[rows], log_times=stream.log_times[rows],
        position=stream.position[rows],
        velocity=None if stream.velocity is None else stream.velocity[rows],
        effort=None if stream.effort is None else stream.effort[rows])


def whole_nis(stream: JointStream, tunings: tuple[JointTuning, ...],
              held: Sequence[Holding]) -> list[float]:
    """Per joint, the mean NIS of its filter at its tuning's q_used and sigma_used over all rows.

    Over the samples identification keeps (a finite position, a stamp after the one
    before; of a held joint its new values only), from the diffuse start at the first n.
    NaN for a joint with no q or sigma, or too few samples.
    """
    stamps = stream.stamps
    # the common case: every reading finite, the stamps increasing: one dt for all joints
    plain = bool(np.all(np.diff(stamps) > 0))
    dt = np.diff(stamps) / NS_PER_S if plain else None
    out = []
    for j, t in enumerate(tunings):
        y = np.ascontiguousarray(stream.position[:, j])
        if dt is not None and not held[j].held and np.isfinite(y).all():
            out.append(_nis(dt, y, t))
            continue
        keep = np.isfinite(y)
        if held[j].held:
            keep &= np.concatenate([[True], np.diff(y) != 0])
        s, y = stamps[keep], y[keep]
        if not np.all(np.diff(s) > 0):  # in stamp order, each after the one before
            order = np.argsort(s, kind='stable')
            order = order[np.concatenate([[True], np.diff(s[order]) > 0])]
            s, y = s[order], y[order]
        out.append(_nis(np.diff(s) / NS_PER_S, y, t))
    return out


def _nis(dt: NDArray[np.float64], y: NDArray[np.float64], tuning: JointTuning) -> float:
    """The mean NIS of the chain filter of ``tuning`` over readings ``y`` ``dt`` (s) apart."""
    n = chain_states(registry.model_class(tuning.model))
    if len(y) <= n or not (tuning.q_used > 0 and tuning.sigma_used > 0):
        return math.nan
    _, M = filter_sums(dt, y, tuning.q_used, tuning.sigma_used ** 2, n)
    return float(M) / (len(y) - n)
