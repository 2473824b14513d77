"""The observer's parameters for a robot, identified from its own bag.

:func:`tune_stream` identifies each joint of a :class:`~joint_observer.offline.streams.JointStream`
(:func:`joint_observer.core.identification.noise.identify_joint`: encoder noise sigma, quantization
step D, process noise q, and d, b where the bag has effort); :func:`observer_parameters`
turns that into the observer's raw parameters: a kinematic model (white acceleration by
default, or white jerk: :data:`KINEMATIC_MODELS`; no input), a Kalman filter, the stream's
median rate and a gap timeout of :data:`TIMEOUT_PERIODS` periods. ``joint-observer replay
BAG`` with no ``--config`` runs them; ``joint-observer tune BAG -o params.yaml`` writes them.

Each joint's filter takes the identification's ``q_used`` and ``sigma_used``: the
estimates where the data identify them, the rule of
:func:`joint_observer.core.identification.noise._used_noise` where they cannot be told from 0
(docs/TUNING.md, "What the data cannot identify"). A joint whose noise cannot be
identified at all (it does not move, too few samples) gets the median q of the joints
that could be, or the schema's default, and its positions' spread as sigma (at least
:data:`SIGMA_FLOOR`): the Kalman filter needs sigma > 0.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.config import OBSERVER, ObserverConfig, parse_observer, registry
from joint_observer.core.estimators.kalman_bank import KalmanBank
from joint_observer.core.identification.noise import (
    FIND,
    SUBSET_FROM,
    Holding,
    IdentificationError,
    JointTuning,
    PreparedJoint,
    SearchedJoint,
    chain_states,
    detect_holding,
    judge_prepared,
    log_likelihood,
    prepare_joint,
    quantization_step,
    search_prepared,
)
from joint_observer.core.models.base import quantization_variance
from joint_observer.core.models.white_acceleration import WhiteAcceleration
from joint_observer.core.schema import by_name
from joint_observer.core.units import NS_PER_S
from joint_observer.offline.streams import JointStream

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

#: a gap of this many median periods resets the estimate (at least the schema's timeout)
TIMEOUT_PERIODS = 10
#: sigma (rad) of a joint whose spread is zero and whose encoder is on no lattice
SIGMA_FLOOR = 1e-6
#: the relative distance of 2 pi / D from an integer below which D is counts_per_revolution
COUNTS_RTOL = 1e-6
#: positions are refused beyond this many times the largest one in the bag (a wheel's grows)
POSITION_MARGIN = 10.0


def _is_chain(name: str) -> bool:
    try:
        chain_states(registry.MODELS[name])
    except IdentificationError:
        return False
    return True


#: the registered models a bag can be tuned for: chains of integrators without input
KINEMATIC_MODELS: tuple[str, ...] = tuple(name for name in registry.MODELS if _is_chain(name))

#: ``model`` for the likeliest of KINEMATIC_MODELS (the model-free default)
AUTO_MODEL = 'auto'
#: the model-free default runs the bank of filters (core.estimators.kalman_bank, its
#: defaults: the rule of docs/TUNING.md) for this model, the single filter for the others
BANK_MODEL = 'white_jerk'
BANK_ESTIMATOR = KalmanBank.name
#: readings every model's likelihood is conditioned on: the longest chain's states
GIVEN = max(chain_states(registry.model_class(m)) for m in KINEMATIC_MODELS)


def q_unit(model: str) -> str:
    """The unit of a chain model's q, the noise on its last state: (rad/s^n)^2 s, n states."""
    n = registry.model_class(model).layout.n
    return f'(rad/s^{n})^2 s'


def tune_stream(stream: JointStream, model: str = WhiteAcceleration.name
                ) -> tuple[JointTuning, ...]:
    """Identify every joint of ``stream`` for ``model``, from its own samples (in stamp order).

    ``model`` is one of :data:`KINEMATIC_MODELS`; each tuning's q is the intensity of the
    noise on its last state (the acceleration's or the jerk's).

    Raises:
        ConfigError: ``model`` is not a registered model.
        IdentificationError: ``model`` is no chain of integrators.

    """
    return tune_streams(stream, (model,))[model]


def tune_streams(stream: JointStream, models: Sequence[str], *, report: bool = True,
                 subset: bool = False, prepared: Sequence[PreparedJoint] | None = None
                 ) -> dict[str, tuple[JointTuning, ...]]:
    """:func:`tune_stream` for each of ``models``, by model.

    Each joint's samples are taken once for all the models, and what does not depend on
    the model (the quantization step, d and b) found once: ``prepared``, the stream's
    :func:`prepared_joints` (else prepared here), keeps them, and the sums of the
    searches, for a caller that tunes the stream again
    (:func:`~joint_observer.core.identification.noise.identify_prepared`; ``report`` and
    ``subset`` as there: False, no innovations' whiteness; True, a long joint identified
    on its subset alone).

    Raises:
        ConfigError: a model is not a registered model.
        IdentificationError: a model is no chain of integrators.

    """
    searched = search_streams(stream, models, subset=subset, prepared=prepared)
    return {model: tuple(s.tuning(report=report) for s in joints)
            for model, joints in searched.items()}


def search_streams(stream: JointStream, models: Sequence[str], *, subset: bool = False,
                   prepared: Sequence[PreparedJoint] | None = None
                   ) -> dict[str, tuple[SearchedJoint, ...]]:
    """:func:`tune_streams`'s searches, by model: each joint's optimum and log-likelihood.

    Each joint's tuning is its :meth:`SearchedJoint.tuning
    <joint_observer.core.identification.noise.SearchedJoint.tuning>` (what
    :func:`tune_streams` gives): made for the models a caller keeps alone.
    """
    classes = [registry.model_class(model) for model in models]
    prepared = prepared_joints(stream) if prepared is None else prepared
    per_joint = [search_prepared(joint, classes, given=GIVEN, subset=subset)
                 for joint in prepared]
    return {model: tuple(t[i] for t in per_joint) for i, model in enumerate(models)}


def prepared_joints(stream: JointStream) -> tuple[PreparedJoint, ...]:
    """Each joint's samples prepared for its identification, in the stream's order.

    :func:`~joint_observer.core.identification.noise.prepare_joint` of the samples it is
    identified on (:func:`_identified_samples`); the joints that keep every sample share
    their times. Each keeps its d and b and its likelihood's sums as they are found, for
    every model and search it is given to; its positions are a copy of the stream's
    column (an hour at 1 kHz: 29 MB a joint), so they are kept no longer than a tuning.
    """
    in_order = bool(np.all(np.diff(stream.stamps) > 0))
    joints: list[PreparedJoint] = []
    shared: PreparedJoint | None = None  # the first joint of every sample, its times shared
    for j, (name, holding) in enumerate(zip(stream.joints, holdings(stream), strict=True)):
        keep = _identified_samples(stream, j, holding)
        y = np.ascontiguousarray(stream.position[keep, j])  # its copy, taken once
        # the samples identified are those the holding's step was found on: each, in order
        plain = in_order and not holding.held and bool(np.isfinite(y).all())
        joints.append(prepare_joint(
            stream.stamps if plain else stream.stamps[keep], y,
            None if stream.effort is None else stream.effort[keep, j], name=name,
            quantization=quantization_steps(stream)[j] if plain else FIND,
            like=shared if plain else None))
        shared = joints[-1] if plain and shared is None else shared
    return tuple(joints)


def _identified_samples(stream: JointStream, j: int, holding: Holding
                        ) -> NDArray[np.bool_] | slice:
    """The samples joint ``j`` is identified on: a held one's new values (a repeat is none).

    Every sample (a slice: the columns are not copied) where the joint is not held.
    """
    return _new_values(stream.position[:, j]) if holding.held else slice(None)


def _new_values(position: NDArray[np.float64]) -> NDArray[np.bool_]:
    """The samples whose reading differs from the one before (the first one too)."""
    return np.concatenate([[True], np.diff(position) != 0])


#: what is found once per stream, by the stream's id and what: tune, its report and its
#: parameters each ask for the holdings
_PER_STREAM: dict[tuple[int, str], tuple[Any, ...]] = {}


def _once(stream: JointStream, what: str, find: Callable[[], tuple[Any, ...]]
          ) -> tuple[Any, ...]:
    """``find()`` of ``stream``, found once (kept while the stream lives: its id is not reused)."""
    key = (id(stream), what)
    found = _PER_STREAM.get(key)
    if found is None:
        found = find()
        _PER_STREAM[key] = found
        weakref.finalize(stream, _PER_STREAM.pop, key, None)
    return found


def holdings(stream: JointStream) -> tuple[Holding, ...]:
    """Each joint's held samples (:func:`~.core.identification.noise.detect_holding`).

    Found once per stream (:func:`_column_figures`).
    """
    return tuple(holding for _, holding in _column_figures(stream))


def quantization_steps(stream: JointStream) -> tuple[float | None, ...]:
    """Each joint's encoder step over its finite readings, in the stream's order, or None.

    :func:`~.core.identification.noise.quantization_step`, found once per stream
    (:func:`_column_figures`).
    """
    return tuple(step for step, _ in _column_figures(stream))


def _column_figures(stream: JointStream) -> tuple[tuple[float | None, Holding], ...]:
    """Per joint, its quantization step and its holding, from one contiguous copy of its column.

    A column of the (T, N) positions is strided (N floats apart: a cache line a reading at
    7 joints), and the two take some fifteen passes over it: each joint's is copied once
    (an hour at 1 kHz: 29 MB, kept while its figures are found), the same floats.
    """
    def figures(j: int) -> tuple[float | None, Holding]:
        y = np.ascontiguousarray(stream.position[:, j])
        # quantization_step takes the finite readings itself
        step = quantization_step(y) if np.count_nonzero(np.isfinite(y)) > 1 else None
        return step, detect_holding(stream.stamps, y, step)

    return _once(stream, 'columns', lambda: tuple(figures(j)
                                                  for j in range(len(stream.joints))))


def holding_report(stream: JointStream) -> str:
    """One line per joint: its exact repeats, true update rate and whether they are held."""
    lines = [(f'{stream.topic}: held samples (a value republished unchanged: predicted only '
              'with held_samples)')]
    for name, h in zip(stream.joints, holdings(stream), strict=True):
        lines.append(f'  {name}: {"HELD" if h.held else "not held"}: {h.reason} (repeats '
                     f'{h.repeats:.1%}, update rate {h.update_rate:.3g} Hz, run length '
                     f'{h.run_length:.3g} samples, cv {h.run_cv:.2g})')
    return '\n'.join(lines)


def counts_per_revolution(step: float | None) -> int:
    """2 pi / D when that is an integer (within COUNTS_RTOL), else 0 (no such encoder)."""
    if step is None or step <= 0:
        return 0
    counts = 2.0 * math.pi / step
    return round(counts) if abs(counts - round(counts)) <= COUNTS_RTOL * counts else 0


def _noise(tuning: JointTuning, default_q: float) -> tuple[float, int, float]:
    """(encoder_noise rad, counts_per_revolution, process_noise) of one joint."""
    counts = counts_per_revolution(tuning.quantization)
    sigma = tuning.sigma_used
    if counts and tuning.quantization is not None:  # the observer adds D^2 / 12 itself
        sigma = (tuning.sigma_beyond_quantization if tuning.sigma_used == tuning.sigma
                 and tuning.sigma_beyond_quantization is not None
                 else math.sqrt(max(sigma ** 2 - quantization_variance(tuning.quantization),
                                    0.0)))
    elif not sigma > 0:
        sigma = SIGMA_FLOOR
    q = tuning.q_used if tuning.q_used > 0 and math.isfinite(tuning.q_used) else default_q
    return float(sigma), counts, float(q)


#: a rate within this fraction of a whole number of Hz is written as that number
RATE_SNAP = 0.005
#: significant digits a rate is written with otherwise
RATE_DIGITS = 3


def nominal_rate(rate: float) -> float:
    """A median sample rate (Hz) as a user writes it: 30 for 29.9995, 50 for 49.93, 12.5.

    Rounded to RATE_DIGITS significant digits, and to the nearest whole number of Hz
    within RATE_SNAP (0.5 %) of it: the median step of a jittered stream is not known
    better (wheel_base_50hz's steps spread over +-40 % of its period; the standard error of
    their median over 3000 steps is about 0.5 %), and ``rate`` is the observer's nominal
    rate (the period of its stability check and its timeout), not a measured figure.
    """
    if not (rate > 0 and math.isfinite(rate)):
        return rate
    whole = float(round(rate))
    if whole >= 1 and abs(rate - whole) <= RATE_SNAP * whole:
        return whole
    return float(f'{rate:.{RATE_DIGITS}g}')


def message_rate(stream: JointStream) -> float:
    """The stream's median message rate (Hz) from its header stamps; 0 if none are apart.

    The rate the observer takes its messages at, which is the nominal rate of its config:
    a servo that holds its reading publishes at its own rate, and each repeat is a step
    of the filter (predicted only with held_samples), though its joints' new values, from
    which their noise is identified, come slower.
    """
    steps = np.diff(stream.stamps)
    steps = steps[steps > 0]
    return NS_PER_S / float(np.median(steps)) if len(steps) else 0.0


def observer_parameters(stream: JointStream, tunings: Sequence[JointTuning]) -> dict[str, Any]:
    """The raw observer parameters of ``stream`` with the noise (and model) of ``tunings``."""
    identified = [t.q_used for t in tunings if t.q_used > 0 and math.isfinite(t.q_used)]
    default_q = float(np.median(identified)) if identified else by_name(
        OBSERVER, 'process_noise').default[0]
    noise = [_noise(t, default_q) for t in tunings]
    measured = message_rate(stream)
    rates = [t.rate for t in tunings if t.rate > 0]  # each joint's median sample rate
    if measured <= 0 and rates:  # no two stamps apart: the joints' own
        measured = float(np.median(rates))
    rate = min(max(nominal_rate(measured), 1.0), 1e5) if measured > 0 else by_name(
        OBSERVER, 'rate').default
    timeout = min(max(by_name(OBSERVER, 'timeout').default, TIMEOUT_PERIODS / rate), 3600.0)
    peak = peak_position(stream)
    model = tunings[0].model if tunings else WhiteAcceleration.name
    return {
        'joints': list(stream.joints),
        'joints_by_index': stream.by_index,
        'model': model,
        # white jerk: the bank of three filters at 10 q, 0.1 q, 1e-3 q (its defaults), the
        # likeliest followed (core.estimators.kalman_bank; docs/TUNING.md, "The bank in
        # the no-config default")
        'estimator': BANK_ESTIMATOR if model == BANK_MODEL else 'kalman',
        'input_source': 'none',
        'rate': float(rate),
        'timeout': float(timeout),
        'encoder_noise': [n[0] for n in noise],
        'counts_per_revolution': [n[1] for n in noise],
        'process_noise': [n[2] for n in noise],
        'max_position': max(by_name(OBSERVER, 'max_position').default, POSITION_MARGIN * peak),
        # the model-free default follows motion that is not white acceleration
        # (docs/TUNING.md, bench/modes.py), and predicts only across held samples
        'process_noise_adaptation': True,
        'held_samples': any(h.held for h in holdings(stream)),
    }


def peak_position(stream: JointStream) -> float:
    """The largest finite |position| (rad) of the stream (0 with none), without a copy of it."""
    peaks = []
    for j in range(stream.position.shape[1]):
        y = stream.position[:, j]
        top, bottom = np.fmax.reduce(y, initial=-np.inf), np.fmin.reduce(y, initial=np.inf)
        if not (math.isfinite(top) and math.isfinite(bottom)):  # an infinite reading
            y = y[np.isfinite(y)]
            top, bottom = y.max(initial=-np.inf), y.min(initial=np.inf)
        peaks += [abs(v) for v in (top, bottom) if math.isfinite(v)]
    return float(max(peaks, default=0.0))


def model_free_config(stream: JointStream, model: str = AUTO_MODEL
                      ) -> tuple[ObserverConfig, tuple[JointTuning, ...]]:
    """The observer config of ``stream`` for ``model`` tuned from its own samples, and the tunings.

    ``model`` is one of :data:`KINEMATIC_MODELS` (white_acceleration, white_jerk), or
    :data:`AUTO_MODEL` (the default): the likeliest of them (:func:`choose_model`).
    """
    config, choice = model_free(stream, model)
    return config, choice.tunings


def model_free(stream: JointStream, model: str = AUTO_MODEL
               ) -> tuple[ObserverConfig, ModelChoice]:
    """:func:`model_free_config`, with the choice of the model (its log-likelihoods)."""
    choice = tune_model(stream, model)
    return parse_observer(observer_parameters(stream, choice.tunings)), choice


@dataclass(frozen=True)
class ModelChoice:
    """The tunings of one model for a stream and, when chosen, every model's log-likelihood.

    ``log_likelihood``: per model of :data:`KINEMATIC_MODELS` the sum over the joints of
    ln p(readings | the first :data:`GIVEN` readings) at the joint's identified q and sigma
    (nats), and ``candidates`` every model's tunings; both empty when the model was named,
    not chosen. The kept model's tunings have their innovations' whiteness judged; the
    other candidates' do not (None: no pass over the stream for a model not kept).
    ``innovations``: the kept model's normalized innovations per joint, on the samples it
    was identified on (what its whiteness was judged on), when asked for; else empty.
    """

    model: str
    tunings: tuple[JointTuning, ...]
    log_likelihood: dict[str, float]
    candidates: Mapping[str, tuple[JointTuning, ...]]
    innovations: tuple[NDArray[np.float64], ...] = ()

    @property
    def line(self) -> str:
        """One line on the choice ('' when the model was named)."""
        if not self.log_likelihood:
            return ''
        others = ', '.join(f'{m} {v:.1f}' for m, v in self.log_likelihood.items())
        return (f'model {self.model}: the likeliest (summed log-likelihood of the joints, '
                f'nats: {others}; both with two parameters, q and sigma, per joint)')


def tune_model(stream: JointStream, model: str = AUTO_MODEL, *, innovations: bool = False
               ) -> ModelChoice:
    """The tunings of ``stream`` for ``model``, or for the likeliest model with AUTO_MODEL.

    ``innovations``: keep the tunings' normalized innovations (``ModelChoice.innovations``:
    e.g. for the tune report's PNG, which then needs no pass of its own).
    """
    if model == AUTO_MODEL:
        return choose_model(stream, innovations=innovations)
    joints = prepared_joints(stream)
    tunings, nus = _judged(model, tune_streams(stream, (model,), report=False,
                                               prepared=joints)[model], joints)
    return ModelChoice(model, tunings, {}, {}, nus if innovations else ())


def _judged(model: str, tunings: Sequence[JointTuning], joints: Sequence[PreparedJoint]
            ) -> tuple[tuple[JointTuning, ...], tuple[NDArray[np.float64], ...]]:
    """``tunings`` of ``model`` (``report=False``), their whiteness judged, and the innovations.

    Each joint's innovations are those it was judged on
    (:func:`~joint_observer.core.identification.noise.judge_prepared`: on the samples it
    was identified on, ``joints``).
    """
    cls = registry.model_class(model)
    judged = [judge_prepared(t, joint, cls) for t, joint in zip(tunings, joints, strict=True)]
    return tuple(t for t, _ in judged), tuple(nu for _, nu in judged)


def choose_model(stream: JointStream, *, innovations: bool = False) -> ModelChoice:
    """Every model of KINEMATIC_MODELS identified on ``stream``, the likeliest kept.

    One model for the whole stream (a params file has one ``model``): the one whose
    log-likelihood (:func:`joint_log_likelihoods`) summed over the joints is highest (over
    the joints where every model's is finite), the first of KINEMATIC_MODELS
    (white_acceleration) on a tie. Each model has the same parameters per joint, q and
    sigma (white_jerk has one more state, not one more parameter), so the likelihood ranks
    them as AIC and BIC do. The innovations' whiteness is judged for the model kept alone
    (``innovations``: as :func:`tune_model`).

    A long stream (more than SUBSET_FROM messages: 400 000, under 7 minutes at 1 kHz) is
    chosen for on its joints' subsets (SUBSET_BLOCKS blocks spread evenly over each,
    SUBSET_SAMPLES in all, the same blocks for every model: their likelihoods compare as
    the whole stream's do), and the model kept (with white acceleration, the velocity
    filler's model, when it is another) identified on the whole stream: a whole-stream
    search costs some five passes over it, a subset's a few over a tenth or less of it.
    The gap between two models' log-likelihoods grows with the samples: where 100 000 do
    not tell them apart, the models follow the joint alike. ``log_likelihood`` is then
    the subsets', and ``candidates`` holds the other model's tunings of its subsets.
    """
    long = len(stream.stamps) > SUBSET_FROM
    joints = prepared_joints(stream)
    searched = search_streams(stream, KINEMATIC_MODELS, subset=long, prepared=joints)
    per_joint = {m: joint_log_likelihoods(stream, ss) for m, ss in searched.items()}
    finite = np.logical_and.reduce([np.isfinite(v) for v in per_joint.values()])
    ll = {m: float(np.sum(v[finite])) for m, v in per_joint.items()}
    best = max(KINEMATIC_MODELS, key=lambda m: (ll[m], -KINEMATIC_MODELS.index(m)))
    candidates = _Candidates(searched)
    if long:  # the other model's subset tunings made now: the joints are not kept
        whole = tuple(dict.fromkeys((best, registry.OBSERVER_MODEL.name)))
        candidates.update(tune_streams(stream, whole, report=False, prepared=joints))
        candidates.complete()
    kept, nus = _judged(best, candidates[best], joints)
    candidates.update({best: kept})
    return ModelChoice(best, kept, ll, candidates, nus if innovations else ())


class _Candidates(Mapping[str, tuple[JointTuning, ...]]):
    """Every model's tunings of :func:`choose_model`, a model's made when first asked for.

    The model not kept was searched (its log-likelihood is the choice's) and its tuning
    (its errors, bounds, predicted std: some passes and a DARE more) is made from the
    same sums, the very tuning made at once, only when a caller takes it (the tune's
    velocity filler, when white_jerk is kept); until then it holds the joints' searches.
    """

    def __init__(self, searched: dict[str, tuple[SearchedJoint, ...]]) -> None:
        self._order = list(searched)
        self._searched = dict(searched)
        self._made: dict[str, tuple[JointTuning, ...]] = {}

    def __getitem__(self, model: str) -> tuple[JointTuning, ...]:
        if model not in self._made:
            joints = self._searched.pop(model)  # KeyError: no such model
            self._made[model] = tuple(s.tuning(report=False) for s in joints)
        return self._made[model]

    def __iter__(self) -> Iterator[str]:
        return iter(self._order)

    def __len__(self) -> int:
        return len(self._order)

    def update(self, tunings: Mapping[str, tuple[JointTuning, ...]]) -> None:
        """Take these models' tunings as made (in place of their searches)."""
        for model, made in tunings.items():
            self._searched.pop(model, None)
            self._made[model] = made
            if model not in self._order:
                self._order.append(model)

    def complete(self) -> None:
        """Make every model's tunings now (the searches are then no longer held)."""
        for model in list(self._searched):
            self[model]


def joint_log_likelihoods(stream: JointStream,
                          tunings: Sequence[JointTuning | SearchedJoint]) -> NDArray[np.float64]:
    """Per joint, the log-likelihood (nats) of its readings at its identified q and sigma.

    :func:`~joint_observer.core.identification.log_likelihood` over the samples the joint
    was identified on, given the first :data:`GIVEN` (NaN where there are too few, or no
    sigma): the tuning's own where :func:`tune_stream` found it (from the search's sums,
    no pass over the stream), else by a pass. A joint's search (:func:`search_streams`)
    serves as its tuning: the tuning is made only where its log-likelihood is not known.
    """
    out = np.full(len(tunings), np.nan)
    for j, (t, holding) in enumerate(zip(tunings, holdings(stream), strict=True)):
        if t.log_likelihood is not None:
            out[j] = t.log_likelihood
            continue
        if isinstance(t, SearchedJoint):
            t = t.tuning(report=False)  # noqa: PLW2901 - the joint's tuning in its place
        keep = _identified_samples(stream, j, holding)
        out[j] = log_likelihood(stream.stamps[keep], stream.position[keep, j], t.q, t.sigma,
                                model=registry.model_class(t.model), given=GIVEN)
    return out


def summary(stream: JointStream, tunings: Sequence[JointTuning], config: ObserverConfig,
            choice: ModelChoice | None = None) -> str:
    """What a model-free replay runs: the stream's joints and each joint's identified noise.

    With ``choice``, its line (why this model) follows the first.
    """
    how = 'by index (the stream names no joint)' if stream.by_index else 'by name'
    unit = q_unit(config.model.name)
    bank = config.estimator == KalmanBank.name
    what = 'bank of Kalman filters' if bank else 'Kalman filter'
    members = (f'; the likeliest of its {len(config.values["bank_factors"])} followed' if bank
               else '')
    lines = [(f'no --config: model-free {what} ({config.model.name}, no input{members}) at '
              f'{config.rate:.4g} Hz, gap timeout {config.timeout:.3g} s, noise identified '
              f'from {stream.topic} ({stream.rows} of {stream.messages} messages; joints {how})')]
    if choice is not None and choice.line:
        lines.append(f'  {choice.line}')
    lines += [f'  not estimated: {stream_count} messages with the joints {", ".join(names)}'
              for names, stream_count in stream.other_name_sets]
    for t, q in zip(tunings, config.process_noise, strict=True):
        step = f', quantization {t.quantization:.3g} rad' if t.quantization else ''
        note = '; '.join(n for n in (t.note, t.used_note) if n)
        note = f' ({note})' if note else ''
        lines.append(f'  {t.name}: sigma {t.sigma_used:.3g} rad{step}, q {q:.3g} {unit}{note}')
    held = [name for name, h in zip(stream.joints, holdings(stream), strict=True) if h.held]
    if held:
        lines.append(f'  held samples (predicted only): {", ".join(held)}')
    return '\n'.join(lines)
