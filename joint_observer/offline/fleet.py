"""A fleet of bags: every bag under a folder through one command, in parallel.

A fleet folder is a folder without a metadata.yaml that does not hold exactly one
.mcap/.db3 file itself (such a folder is one bag, a recording that died before writing its
metadata: :func:`joint_observer.bags.source.resolve`). Its bags, found by
:func:`find_bags`, are the folders below it with a metadata.yaml (not searched further)
and every bare .mcap/.db3 file in the others, sorted by their path relative to the folder.

Each bag is a :class:`BagJob`, run by :func:`run_job` with the command's job function in
:data:`JOBS` (the same function ``joint-observer COMMAND BAG`` calls, in
:mod:`joint_observer.offline.bag_commands`), in this process, in local processes
(:func:`run_local`) or on a dask.distributed cluster (:func:`connect`, :func:`run_dask`).
A job writes its outputs and its report (``NAME.txt``) into the output folder, named after
the bag's path relative to the fleet folder (:func:`output_name`), and returns its
:class:`SummaryRow` s: one per joint, or one with the error of a bag that failed (which
never stops the others). :func:`write_summary` writes them as ``summary.csv``.

A row holds the noise and the velocity std of the observer the command ran or tuned:

- ``replay``: sigma = sqrt(R), the encoder noise with the quantization's D^2 / 12 (rad),
  and q ((rad/s^2)^2 s) of the config replayed (identified from the bag without
  ``--config``); velocity std: the steady-state std of the velocity error that estimator
  has at that rate, from :func:`joint_observer.core.closed_loop.analysis.analyze` (rad/s);
  resets and drops: the replay's totals over the bag's samples (the same on each joint's row).
- ``tune``: sigma and q as identified (q the observer parameters use where none could be),
  the predicted velocity std of the tuned Kalman filter (rad/s), no resets, and as drops
  the joint's samples the identification left out.

A bag's outputs are complete or absent: the job writes them in ``.fleet/NAME.partial/``
of the output folder, and :func:`run_job` renames each into place once the job is done,
then writes the bag's record ``.fleet/NAME.json`` (its outputs, rows and error), the mark
that it is done. :func:`finished` reads the records back: a resumed fleet skips the bags
done (outputs all there, no error, the same command and options) and writes the summary
of all. A fleet stopped by SIGTERM or SIGINT (:func:`stopping`, :class:`Stopped`) stops
its local workers (:func:`run_local`) or cancels its tasks on the cluster
(:func:`run_dask`); a local worker also dies with the command if that is killed outright
(it watches the command's process: :func:`_worker_start`).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import multiprocessing
import os
import select
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Any

import numpy as np

from joint_observer.bags.source import STORAGE_SUFFIX, one_line
from joint_observer.core.errors import JointObserverError, ModelError
from joint_observer.core.state import VELOCITY

#: the summary table's columns, in order
COLUMNS = ('bag', 'joint', 'sigma', 'q', 'velocity_std', 'resets', 'drops', 'error')
SUMMARY = 'summary.csv'
#: the hidden folder of the output that holds each bag's record and its outputs in the making
STATE = '.fleet'
#: joins the parts of a bag's relative path into its outputs' name
NAME_SEPARATOR = '__'
#: the velocity-error std of each estimator, by its name, among the analysis' figures
VELOCITY_STD = {'kalman': 'kalman_velocity_std', 'luenberger': 'luenberger_velocity_std',
                'finite_difference': 'fd_velocity_std'}


class FleetError(JointObserverError):
    """A fleet cannot run: no bags, an output folder in the way, no scheduler to reach."""


class Stopped(BaseException):
    """The fleet was stopped by a signal (``signum``): raised in the command's main thread."""

    def __init__(self, signum: int) -> None:
        """The stop by signal ``signum``."""
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@contextlib.contextmanager
def stopping(*signums: int) -> Iterator[None]:
    """Inside the block, each of ``signums`` (SIGTERM, SIGINT) raises :class:`Stopped`.

    Whatever the handler before was (a shell starts a background process with SIGINT
    ignored); it is restored after.
    """
    def stop(signum: int, _frame: object) -> None:
        raise Stopped(signum)

    before = {s: signal.signal(s, stop) for s in signums}
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)


@dataclass(frozen=True)
class SummaryRow:
    """One joint of one bag in the summary (units as in the module docstring)."""

    bag: str  # the bag's path relative to the fleet folder (POSIX separators)
    joint: str = ''
    sigma: float | None = None
    q: float | None = None
    velocity_std: float | None = None
    resets: int | None = None
    drops: int | None = None
    error: str = ''

    def cells(self) -> list[str]:
        """The row as the CSV's text cells, floats to 6 significant digits, None empty."""
        return [_cell(getattr(self, name)) for name in COLUMNS]


def _cell(value: object) -> str:
    if value is None:
        return ''
    return f'{value:.6g}' if isinstance(value, float) else str(value)


@dataclass(frozen=True)
class BagJob:
    """One bag of a fleet: where it is, its outputs' name and folder, the command's options.

    ``bag`` and ``out_dir`` are absolute (a worker elsewhere has another working
    directory), ``rel`` is the bag's path relative to the fleet folder, ``name`` its
    outputs' name (:func:`output_name`). ``options``: ``topic`` and ``config`` (a params
    YAML, replay only), as the command's ``--topic`` and ``--config``; None the default.
    """

    bag: str
    rel: str
    name: str
    out_dir: str
    options: Mapping[str, Any] = field(default_factory=dict)

    def output(self, suffix: str = '') -> Path:
        """The output ``NAME + suffix`` in the output folder."""
        return Path(self.out_dir) / f'{self.name}{suffix}'


@dataclass(frozen=True)
class BagResult:
    """What a job did: its outputs, its rows, its error ('' if none), its wall time (s)."""

    name: str
    outputs: tuple[str, ...]
    rows: tuple[SummaryRow, ...]
    error: str
    seconds: float


Emit = Callable[[str], None]
JobFunction = Callable[[BagJob, Emit], tuple[tuple[str, ...], tuple[SummaryRow, ...]]]


def is_fleet(path: str | Path) -> bool:
    """Whether ``path`` is a fleet folder rather than one bag (see the module docstring)."""
    path = Path(path)
    if not path.is_dir() or (path / 'metadata.yaml').is_file():
        return False
    return sum(1 for f in path.iterdir() if f.is_file() and f.suffix in STORAGE_SUFFIX) != 1


def find_bags(root: str | Path, *, exclude: str | Path | None = None) -> list[Path]:
    """The bags under ``root``, sorted by relative path; ``exclude`` is a folder left out.

    Hidden folders (``.name``) are not searched.
    """
    root = Path(root)
    skip = Path(exclude).resolve() if exclude is not None else None
    found: list[Path] = []
    for folder, dirs, files in os.walk(root):
        here = Path(folder)
        dirs[:] = sorted(d for d in dirs if not d.startswith('.')
                         and (skip is None or (here / d).resolve() != skip))
        if here != root and 'metadata.yaml' in files:
            found.append(here)
            dirs.clear()
            continue
        found += [here / f for f in files if PurePath(f).suffix in STORAGE_SUFFIX]
    return sorted(found, key=lambda p: p.relative_to(root).parts)


def output_name(root: str | Path, bag: str | Path) -> str:
    """The name of a bag's outputs: its path relative to ``root``, parts joined by ``__``.

    A bare bag file loses its suffix: ``robot1/run2`` -> ``robot1__run2``,
    ``robot1/run3.mcap`` -> ``robot1__run3``.
    """
    rel = Path(bag).relative_to(root)
    if Path(bag).is_file():
        rel = rel.with_suffix('')
    return NAME_SEPARATOR.join(rel.parts)


def plan(command: str, root: str | Path, out_dir: str | Path | None,
         options: Mapping[str, Any]) -> list[BagJob]:
    """The jobs of every bag under ``root``; FleetError if there is none, or names collide.

    The output folder is left out of the search when it is under ``root``.
    """
    if command not in JOBS:
        msg = f'no fleet job for {command!r}; the commands with one: {", ".join(JOBS)}'
        raise FleetError(msg)
    bags = find_bags(root, exclude=out_dir)
    if not bags:
        found = sorted(p.name for p in Path(root).iterdir())[:10]
        msg = (f'{root} is not a bag and holds no bag: expected a rosbag2 directory '
               '(metadata.yaml + .mcap/.db3), a .mcap/.db3 file, or a folder with bags in its '
               f'subfolders, found {found if found else "an empty folder"}')
        raise FleetError(msg)
    out = '' if out_dir is None else str(Path(out_dir).resolve())
    jobs = [BagJob(str(bag.resolve()), bag.relative_to(root).as_posix(), output_name(root, bag),
                   out, dict(options)) for bag in bags]
    names = [job.name for job in jobs]
    if twins := sorted({n for n in names if names.count(n) > 1}):
        msg = (f'{root}: bags whose outputs would have the same name: {", ".join(twins)} '
               '(a bag file and a bag folder of the same name side by side)')
        raise FleetError(msg)
    return jobs


def check_output(out_dir: str | Path, *, force: bool, resume: bool = False) -> None:
    """Refuse an output folder that is a file or, without ``force`` or ``resume``, not empty.

    With ``force`` an existing folder is used as it is: each bag's outputs and summary.csv
    are replaced, anything else in it stays; with ``resume`` the bags done stay too. The
    folder is not created here.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        msg = f'{out} is a file: the output of a fleet is a folder (an output per bag, {SUMMARY})'
        raise FleetError(msg)
    if out.is_dir() and any(out.iterdir()) and not (force or resume):
        msg = (f'{out} exists already and is not empty, not overwriting (use --resume to run '
               f"the bags not done yet, --force to replace each bag's outputs and {SUMMARY} "
               'in it)')
        raise FleetError(msg)


def run_job(command: str, job: BagJob) -> BagResult:
    """Run ``command``'s job on one bag; a failure is a result with its error, never a raise.

    The job writes into ``.fleet/NAME.partial/``; its outputs and its report ``NAME.txt``
    (with its error) are then renamed into the output folder, and its record written
    (see the module docstring). A bag that failed keeps only its report.
    """
    lines: list[str] = []
    start = time.perf_counter()
    out = Path(job.out_dir)
    partial = out / STATE / f'{job.name}.partial'
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    inside = dataclasses.replace(job, out_dir=str(partial))

    def emit(line: str) -> None:  # the report names the outputs where they will be
        lines.append(line.replace(str(partial), str(out)))

    try:
        made, rows = JOBS[command](inside, emit)
        error = ''
    except Exception as exc:  # noqa: BLE001 - a bag that fails is a row, not the fleet's end
        error = describe_error(exc)
        lines.append(f'error: {error}')
        made, rows = (), (SummaryRow(job.rel, error=error),)
    log = inside.output('.txt')
    log.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    outputs = tuple(_into_place(Path(p), out) for p in (*made, log))
    result = BagResult(job.name, tuple(map(str, outputs)), rows, error,
                       time.perf_counter() - start)
    _write_record(command, job, result)
    shutil.rmtree(partial, ignore_errors=True)
    return result


def _into_place(made: Path, out: Path) -> Path:
    """Rename an output, whole, from the partial folder into ``out`` (replacing the old)."""
    final = out / made.name
    if final.is_dir() and not final.is_symlink():
        shutil.rmtree(final)
    made.replace(final)
    return final


def _record_path(job: BagJob) -> Path:
    return Path(job.out_dir) / STATE / f'{job.name}.json'


def _write_record(command: str, job: BagJob, result: BagResult) -> None:
    """The bag's record, written whole (a temporary file renamed): it is done."""
    record = {'command': command, 'options': _options(job), 'bag': job.bag,
              'outputs': [Path(p).name for p in result.outputs], 'error': result.error,
              'seconds': result.seconds, 'rows': [dataclasses.asdict(r) for r in result.rows]}
    path = _record_path(job)
    tmp = path.with_suffix('.json.tmp')
    tmp.write_text(json.dumps(record, indent=1), encoding='utf-8')
    tmp.replace(path)


def _options(job: BagJob) -> dict[str, Any]:
    return json.loads(json.dumps(dict(job.options), default=str))  # type: ignore[no-any-return]


def finished(command: str, job: BagJob) -> BagResult | None:
    """The result of a bag done already by ``command`` with the same options, else None.

    Done: its record is there, says no error, and every output it names is there.
    """
    try:
        record = json.loads(_record_path(job).read_text(encoding='utf-8'))
        if (record['command'] != command or record['options'] != _options(job)
                or record['bag'] != job.bag or record['error']):
            return None
        outputs = tuple(Path(job.out_dir) / name for name in record['outputs'])
        rows = tuple(SummaryRow(**row) for row in record['rows'])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not all(p.exists() for p in outputs):
        return None
    return BagResult(job.name, tuple(map(str, outputs)), rows, '', float(record['seconds']))


def describe_error(exc: BaseException) -> str:
    """One line: the message of the package's own errors, else the type and the message."""
    text = one_line(exc)
    if isinstance(exc, (JointObserverError, OSError)):
        return text
    return f'{type(exc).__name__}: {text}' if text else type(exc).__name__


def failed(job: BagJob, exc: BaseException) -> BagResult:
    """The result of a job whose worker failed before the job could say how it went."""
    error = f'the worker failed: {describe_error(exc)}'
    return BagResult(job.name, (), (SummaryRow(job.rel, error=error),), error, 0.0)


def run_local(command: str, jobs: Sequence[BagJob], *, workers: int,
              done: Callable[[BagResult], None] | None = None) -> list[BagResult]:
    """Run the jobs in ``workers`` (>= 1) local processes (1: in this one), in job order.

    ``done`` is called with each result as it comes. Whatever stops the run (a signal's
    :class:`Stopped`, KeyboardInterrupt) stops the workers before it goes on.
    """
    results: dict[str, BagResult] = {}

    def finish(result: BagResult) -> None:
        results[result.name] = result
        if done is not None:
            done(result)

    if workers == 1:
        for job in jobs:
            finish(run_job(command, job))
        return [results[job.name] for job in jobs]
    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=_forkserver(),
                               initializer=_worker_start, initargs=(os.getpid(),))
    try:
        futures: dict[Future[BagResult], BagJob] = {
            pool.submit(run_job, command, job): job for job in jobs}
        for future in as_completed(futures):
            finish(_outcome(future, futures[future]))
    except BaseException:
        _stop_workers(pool)
        raise
    pool.shutdown()
    return [results[job.name] for job in jobs]


def _stop_workers(pool: ProcessPoolExecutor, timeout: float = 2.0) -> None:
    """End the pool's processes now: SIGTERM, SIGKILL for one still there after ``timeout``."""
    processes = list((getattr(pool, '_processes', None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        with contextlib.suppress(OSError, ValueError):
            process.terminate()
    deadline = time.monotonic() + timeout
    for process in processes:
        with contextlib.suppress(OSError, ValueError, AssertionError):
            process.join(max(0.0, deadline - time.monotonic()))
            if process.is_alive():
                process.kill()
                process.join(timeout)


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _worker_start(command_pid: int) -> None:
    """A local worker's start: it dies with the command, and leaves Ctrl-C to it.

    SIGINT is ignored (a terminal sends it to the whole process group; the command stops
    its workers itself). The worker's parent is the forkserver, which lives as long as a
    worker does: so the worker watches the command's process (a pidfd, else a poll) and
    kills itself when that is gone, SIGKILL included; and with PR_SET_PDEATHSIG it is
    killed if the forkserver itself is.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(OSError, AttributeError, TypeError):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    try:
        watched: int | None = os.pidfd_open(command_pid)
    except (AttributeError, OSError):
        watched = None
    threading.Thread(target=_die_with, args=(command_pid, watched), daemon=True,
                     name='fleet-command-watch').start()


def _die_with(pid: int, pidfd: int | None) -> None:
    """Wait for process ``pid`` to end (its pidfd readable, else polled), then SIGKILL this one."""
    if pidfd is not None:
        select.select([pidfd], [], [])
    else:
        while True:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                break
            except PermissionError:
                pass
            time.sleep(0.5)
    os.kill(os.getpid(), signal.SIGKILL)


def _forkserver() -> multiprocessing.context.BaseContext:
    """Workers forked from a server that imported the jobs once, not from this process.

    Forking this process itself would copy whatever threads and locks it holds (a test
    run's, a dask client's) into every worker.
    """
    context = multiprocessing.get_context('forkserver')
    context.set_forkserver_preload([__name__, 'joint_observer.offline.bag_commands'])
    return context


def _outcome(future: Any, job: BagJob) -> BagResult:  # noqa: ANN401 - a local or dask future
    """The future's result, or a failed result if its worker died or could not run it."""
    try:
        return future.result()  # type: ignore[no-any-return]
    except Exception as exc:  # noqa: BLE001 - one bag's lost worker is that bag's row
        return failed(job, exc)


def connect(address: str, *, timeout: float) -> Any:  # noqa: ANN401 - a distributed.Client
    """A dask.distributed client of the scheduler at ``address``; FleetError if unreachable."""
    try:
        from distributed import Client
    except ImportError as exc:
        msg = ('--scheduler needs dask.distributed, which is not installed '
               '(pip install dask distributed)')
        raise FleetError(msg) from exc
    try:
        return Client(address, timeout=timeout)
    except Exception as exc:  # distributed raises OSError, ValueError, TimeoutError, ...
        msg = f'cannot reach the dask scheduler at {address}: {describe_error(exc)}'
        raise FleetError(msg) from exc


def run_dask(client: Any, command: str, jobs: Sequence[BagJob], *,  # noqa: ANN401
             done: Callable[[BagResult], None] | None = None) -> list[BagResult]:
    """Run the jobs on the cluster of ``client``, results in job order.

    Every worker must read the bags' paths (a shared file system) and import this package.
    A stop (a signal's :class:`Stopped`, KeyboardInterrupt) cancels the tasks not done.
    """
    from distributed import as_completed as completed

    futures = {client.submit(run_job, command, job, pure=False): job for job in jobs}
    results: dict[str, BagResult] = {}
    try:
        for future in completed(list(futures)):
            result = _outcome(future, futures[future])
            results[result.name] = result
            if done is not None:
                done(result)
    except BaseException:
        with contextlib.suppress(Exception):
            client.cancel(list(futures), force=True)
        raise
    return [results[job.name] for job in jobs]


def write_summary(results: Sequence[BagResult], out_dir: str | Path) -> Path:
    """Write every result's rows to ``summary.csv`` in ``out_dir``; returns its path."""
    path = Path(out_dir) / SUMMARY
    with path.open('w', encoding='utf-8', newline='') as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        writer.writerows(row.cells() for result in results for row in result.rows)
    return path


def format_table(results: Sequence[BagResult], *, error_width: int = 60) -> str:
    """The summary as an aligned text table, each error cut to ``error_width`` characters."""
    rows = [[*row.cells()[:-1], _cut(row.error, error_width)]
            for result in results for row in result.rows]
    table = [list(COLUMNS), *rows]
    widths = [max(len(r[i]) for r in table) for i in range(len(COLUMNS))]
    return '\n'.join('  '.join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)).rstrip()
                     for r in table)


def _cut(text: str, width: int) -> str:
    return text if len(text) <= width else text[:width - 3] + '...'


# -- the per-bag jobs ---------------------------------------------------------------------------
def replay_job(job: BagJob, emit: Emit) -> tuple[tuple[str, ...], tuple[SummaryRow, ...]]:
    """``joint-observer replay BAG -o OUT``: the estimates as the MCAP bag ``NAME``."""
    from joint_observer.core import config as configuration
    from joint_observer.offline.bag_commands import replay_bag

    path = job.options.get('config')
    cfg = None if path is None else configuration.load(path, 'observer')
    out = job.output()
    outcome = replay_bag(job.bag, cfg, topic=job.options.get('topic'),  # type: ignore[arg-type]
                         output=out, force=True, emit=emit, warn=emit,
                         model=job.options.get('model', 'auto'))
    result, cfg = outcome.result, outcome.config
    sigma = np.sqrt(cfg.noise.R)
    resets, drops = sum(result.resets.values()), sum(result.drops.values())
    rows = tuple(
        SummaryRow(job.rel, joint, float(sigma[j]), float(cfg.process_noise[j]), std,
                   resets, drops)
        for j, (joint, std) in enumerate(zip(cfg.joints, velocity_std(cfg), strict=True)))
    return (str(out),), rows


def velocity_std(config: Any) -> list[float | None]:  # noqa: ANN401 - an ObserverConfig
    """Per joint, the steady-state velocity-error std of the config's estimator (rad/s).

    None for an estimator the analysis has no figure for, or a model it cannot analyze.
    """
    from joint_observer.core.closed_loop.analysis import analyze, kalman_velocity_std

    attribute = VELOCITY_STD.get(config.estimator)
    if attribute is None:
        return [None] * config.n_joints
    try:
        if config.estimator == 'kalman':  # its design alone (solved by the replay already)
            return list(kalman_velocity_std(config))
        return [float(getattr(a, attribute)) for a in analyze(config)]
    except (ModelError, np.linalg.LinAlgError):
        return [None] * config.n_joints


def tune_job(job: BagJob, emit: Emit) -> tuple[tuple[str, ...], tuple[SummaryRow, ...]]:
    """``joint-observer tune BAG -o NAME.yaml``: the params file and its report ``NAME.png``."""
    from joint_observer.offline.bag_commands import tune_bag

    out, png = job.output('.yaml'), job.output('.png')
    outcome = tune_bag(job.bag, topic=job.options.get('topic'), output=out, png=png, emit=emit,
                       model=job.options.get('model', 'auto'))
    q = outcome.parameters['process_noise']
    rows = tuple(
        SummaryRow(job.rel, t.name, float(t.sigma), float(q[j]), t.predicted_velocity_std,
                   None, t.dropped)
        for j, t in enumerate(outcome.tunings))
    return (str(out), str(png)), rows


def smooth_job(job: BagJob, emit: Emit) -> tuple[tuple[str, ...], tuple[SummaryRow, ...]]:
    """``joint-observer smooth BAG -o OUT``: the smoothed states as the MCAP bag ``NAME``.

    The summary's velocity std is the smoothed velocity's median std per joint.
    """
    from joint_observer.core import config as configuration
    from joint_observer.offline.bag_commands import smooth_bag

    path = job.options.get('config')
    cfg = None if path is None else configuration.load(path, 'observer')
    out, png = job.output(), job.output('.png')
    outcome = smooth_bag(job.bag, cfg, topic=job.options.get('topic'),  # type: ignore[arg-type]
                         output=out, png=png, force=True, emit=emit, warn=emit,
                         model=job.options.get('model', 'auto'))
    s, cfg = outcome.result.smoothed, outcome.config
    sigma = np.sqrt(cfg.noise.R)
    std = (np.median(s.std[:, :, VELOCITY], axis=0) if len(s.stamps)
           else np.full(cfg.n_joints, np.nan))
    resets = max(len(s.reasons) - 1, 0)
    drops = sum(s.drops.values())
    rows = tuple(
        SummaryRow(job.rel, joint, float(sigma[j]), float(cfg.process_noise[j]), float(std[j]),
                   resets, drops)
        for j, joint in enumerate(cfg.joints))
    return (str(out), str(png)), rows


#: command -> its per-bag job; a command that runs on a fleet is one entry here
JOBS: dict[str, JobFunction] = {'replay': replay_job, 'tune': tune_job, 'smooth': smooth_job}
