"""One bag's replay, tune and smooth: the single-bag commands' work and a fleet's jobs.

``joint-observer replay|tune|smooth BAG`` and the fleet's per-bag jobs all call these:
:func:`replay_bag`, :func:`tune_bag` and :func:`smooth_bag` read the bag, do the work,
write the outputs and hand each block of their report to ``emit`` (the single-bag command
prints it, a fleet's per-bag job writes it to the bag's log); they return what the fleet's
summary needs. The command checks its arguments and what it would overwrite before calling
them. Each opens its bag once (:func:`joint_observer.bags.open_bag`) and hands the open
bag to every reader: its metadata is parsed once, each of its files opened once, and a
topic read once serves every figure that needs it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from joint_observer.bags import open_bag
from joint_observer.core.config import parse_observer, registry
from joint_observer.offline.comparison import compare_recorded, format_comparison, truth_figures
from joint_observer.offline.estimate_files import write_bag, write_csv
from joint_observer.offline.replay import replay
from joint_observer.offline.streams import joint_stream, read_joint_states, read_joint_stream

# the tuning (scipy.optimize, scipy.special) and its report (matplotlib) are imported
# where they are used: a replay with a config needs neither, and they cost 0.7 s of its start

if TYPE_CHECKING:
    from collections.abc import Callable
    from pathlib import Path

    from joint_observer.bags import BagSource
    from joint_observer.core.config import ObserverConfig
    from joint_observer.core.identification.noise import JointTuning
    from joint_observer.offline.replay import ReplayResult
    from joint_observer.offline.smooth_bag import SmoothResult

@dataclass(frozen=True)
class ReplayOutcome:
    """A replay of one bag: its result, the config it ran, the tunings (None with a config)."""

    result: ReplayResult
    config: ObserverConfig
    tunings: tuple[JointTuning, ...] | None


@dataclass(frozen=True)
class TuneOutcome:
    """A tuning of one bag: its topic, each joint's tuning and the observer parameters."""

    topic: str
    tunings: tuple[JointTuning, ...]
    parameters: dict[str, Any]
    config: ObserverConfig


def replay_bag(bag: str | Path, config: ObserverConfig | None, *, emit: Callable[[str], None],
               warn: Callable[[str], None], topic: str | None = None,
               output: Path | None = None, force: bool = False,
               progress: Callable[[int, int], None] | None = None,
               replayed: Callable[[], None] | None = None,
               model: str = 'auto') -> ReplayOutcome:
    """Replay ``bag`` (model-free when ``config`` is None), write ``output``, report.

    ``output``: a .csv file or an MCAP bag directory (``force`` replaces it). ``warn``
    takes the warning of a damaged bag; ``replayed`` is called once the replay is done,
    before anything more is reported (the command ends its progress line there).
    ``model``: the kinematic model of a model-free replay (``auto``: the likeliest).
    """
    with open_bag(bag) as source:
        return _replay_bag(source, config, emit=emit, warn=warn, topic=topic, output=output,
                           force=force, progress=progress, replayed=replayed, model=model)


def _replay_bag(bag: BagSource, config: ObserverConfig | None, *,
                emit: Callable[[str], None], warn: Callable[[str], None], topic: str | None,
                output: Path | None, force: bool, progress: Callable[[int, int], None] | None,
                replayed: Callable[[], None] | None, model: str) -> ReplayOutcome:
    read, tunings = None, None
    if config is None:
        from joint_observer.offline.long_default import model_free_default

        topic, arrays, report = read_joint_states(bag, topic)
        read = (arrays, report)  # read once: the tuning and the replay take the same
        stream = joint_stream(topic, arrays, report)
        default = model_free_default(stream, model)
        config, tunings = default.config, default.choice.tunings
        emit(default.summary())
        del stream, default  # the columns are the replay's read (the default holds its stream)
    result = replay(bag, config, topic=topic, progress=progress, read=read)
    if replayed is not None:
        replayed()
    if not result.report.complete:
        warn(f'warning: {result.report}')
    emit(f'{result.topic}: {result.read} samples read, {len(result.stamps)} estimates, '
         f'dropped {dict(result.drops) or 0}, resets {dict(result.resets) or 0}')
    if output is not None:
        (write_csv if output.suffix == '.csv' else write_bag)(result, output, force=force)
        emit(f'estimates written to {output}')
    text = truth_figures(bag, result, config)
    if text:
        emit(text)
    comparison = compare_recorded(bag, result)
    if comparison is not None:
        emit(format_comparison(comparison))
    return ReplayOutcome(result, config, tunings)


def tune_bag(bag: str | Path, *, emit: Callable[[str], None], png: Path,
             topic: str | None = None, output: Path | None = None,
             model: str = 'auto') -> TuneOutcome:
    """Identify every joint of ``bag`` for ``model``, report, draw ``png``, write ``output``.

    ``model``: a kinematic model, or ``auto``: the likeliest (the params file names it).

    ``output`` is written whether it exists or not: the command refuses it before.
    """
    from joint_observer.offline.tune_report import format_report, params_yaml, plot_report
    from joint_observer.offline.tuning import holding_report, observer_parameters, tune_model

    with open_bag(bag) as source:
        stream = read_joint_stream(source, topic)
    choice = tune_model(stream, model, innovations=True)  # the PNG's, judged once
    tunings = choice.tunings
    params = observer_parameters(stream, tunings)
    config = parse_observer(params)  # what the observer would refuse, refused here
    if choice.line:
        emit(choice.line)
    emit(format_report(stream.topic, tunings))
    emit(holding_report(stream))
    if not any(t.moves for t in tunings):
        emit(f'{stream.topic}: no joint moves in the bag: sigma is the spread of still '
             'positions and q is not identified (the params file uses the default q)')
    plot_report(tunings, choice.innovations, png)
    emit(f'report drawn in {png}')
    if output is not None:
        filler = choice.candidates.get(registry.OBSERVER_MODEL.name)  # the filler's model
        output.write_text(params_yaml(
            params, source=str(bag), topic=stream.topic,
            white_acceleration=None if filler is None else observer_parameters(stream, filler)),
            encoding='utf-8')
        emit(f'observer parameters written to {output} (rate {config.rate:.4g} Hz, '
             f'{len(config.joints)} joints; a velocity_filler section too)')
    return TuneOutcome(stream.topic, tunings, params, config)


@dataclass(frozen=True)
class SmoothOutcome:
    """A smoothing of one bag: its result, the config it ran, the tunings (None with one)."""

    result: SmoothResult
    config: ObserverConfig
    tunings: tuple[JointTuning, ...] | None


def smooth_bag(bag: str | Path, config: ObserverConfig | None, *, emit: Callable[[str], None],
               warn: Callable[[str], None], png: Path, topic: str | None = None,
               output: Path | None = None, force: bool = False,
               model: str = 'auto',
               progress: Callable[[int, int], None] | None = None,
               smoothed: Callable[[], None] | None = None) -> SmoothOutcome:
    """Smooth ``bag`` (model-free for ``model`` when ``config`` is None), write, draw, report.

    ``output``: a .csv file or an MCAP bag directory (``force`` replaces it); ``png`` the
    plot; ``smoothed`` is called once the smoothing is done (the command ends its progress
    line there).
    """
    with open_bag(bag) as source:
        return _smooth_bag(source, config, emit=emit, warn=warn, png=png, topic=topic,
                           output=output, force=force, model=model, progress=progress,
                           smoothed=smoothed)


def _smooth_bag(bag: BagSource, config: ObserverConfig | None, *,
                emit: Callable[[str], None], warn: Callable[[str], None], png: Path,
                topic: str | None, output: Path | None, force: bool, model: str,
                progress: Callable[[int, int], None] | None,
                smoothed: Callable[[], None] | None) -> SmoothOutcome:
    from joint_observer.offline.long_default import model_free_default
    from joint_observer.offline.smooth_bag import (
        plot_smoothed,
        smooth_stream,
        smoothed_columns,
    )
    from joint_observer.offline.smooth_bag import truth_figures as smoothed_truth
    from joint_observer.offline.smooth_bag import write_bag as write_smoothed_bag
    from joint_observer.offline.smooth_bag import write_csv as write_smoothed_csv

    stream = read_joint_stream(bag, topic)
    tunings = None
    if config is None:
        default = model_free_default(stream, model)
        config, tunings = default.config, default.choice.tunings
        emit(default.summary())
        del default  # it holds the stream it was identified on: its columns too
    stream = smoothed_columns(stream, config)  # the columns it does not read freed
    result = smooth_stream(stream, config, progress=progress)
    if smoothed is not None:
        smoothed()
    s = result.smoothed
    if not stream.report.complete:
        warn(f'warning: {stream.report}')
    emit(f'{result.topic}: {result.read} messages read, {len(s.stamps)} smoothed '
         f'({", ".join(result.states)} and their std), dropped {dict(s.drops) or 0}')
    emit(result.segments())
    if output is not None:
        write = write_smoothed_csv if output.suffix == '.csv' else write_smoothed_bag
        write(result, output, force=force)
        emit(f'smoothed states written to {output}')
    plot_smoothed(result, png)
    emit(f'plot {png}')
    figures = smoothed_truth(bag, result, by_index=stream.by_index)
    if figures:
        emit(figures)
    return SmoothOutcome(result, config, tunings)
