"""``joint-observer demo``: the closed loop live, recorded, judged, and its figures.

Starts ``sim_joint``, ``observer`` and ``controller`` on a private ROS_DOMAIN_ID
(:class:`joint_observer.live.launcher.Graph`): in one process on one executor (``loop``, the
default: a third of the CPU of three processes) or, with ``--separate``, as a process each.
Records every contract topic from this process into ``OUT/demo_<YYYYmmdd_HHMMSS>/bag``
(rosbag2 MCAP, log times = the publishers' send times), waits for estimates to flow, runs
for ``--duration`` s, stops the nodes, reads the bag back and prints the velocity RMSE of
the estimate and of finite differences against the truth, the lesson's theory
sqrt(2) sigma / Ts, the estimate rate and drops and the regulation error, then the loop's
verdict (:mod:`joint_observer.offline.verdict`: the commands' sources, q_true against the nominal
closed-loop response, the simulator's lag, each process's CPU), written beside the bag as
``verdict.json``. A loop that did not close exits 1 with one line naming the cause.

``--lockstep``: the simulator takes sample k+1 only once the command answering sample k has
come, on a published /clock (``duration`` is then simulated seconds, at least 4.002 for the
lab's lines): the lesson's mini-lab live through ROS, its five lines printed from the bag.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from joint_observer.cli import CliError
from joint_observer.live.launcher import Graph, GraphError

if TYPE_CHECKING:
    import threading
    from collections.abc import Callable

    from joint_observer.live.recorder import Recorder, RosSession
    from joint_observer.offline.figures import RunData

HELP = 'run the three nodes on a private ROS domain, record a bag, print the figures and plot'
ESTIMATES = '/joint_states_estimated'
TRUTH = '/joint_states_true'
#: topics that must flow before the clock starts (/diagnostics comes once a second)
FLOWING = ('/joint_states', '/joint_states_true', ESTIMATES, '/effort_commands')


#: the lab's lines (t = 0, 1, 2, 3, 4 s), which need 4002 samples
LAB_LINES = 5
#: seconds of wall time a lockstep run may take per simulated second, beyond the start-up
LOCKSTEP_WALL_PER_S = 30.0
#: samples a lockstep run records beyond its target
LOCKSTEP_EXTRA = 20


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """--duration, --config, --out, --transient, --startup-timeout, --separate, --lockstep."""
    parser.add_argument('--duration', type=float, default=10.0, metavar='S',
                        help='seconds to run once estimates flow (default 10)')
    parser.add_argument('--config', type=Path, default=None, metavar='FILE',
                        help="ROS 2 params YAML for the three nodes (default: the package's "
                             'config/default.yaml)')
    parser.add_argument('--out', type=Path, default=Path('out'), metavar='DIR',
                        help='where the run folder demo_<date>_<time> goes (default ./out)')
    parser.add_argument('--transient', type=float, default=1.0, metavar='S',
                        help='seconds after the first estimate left out of the figures '
                             '(default 1)')
    parser.add_argument('--startup-timeout', type=float, default=30.0, metavar='S',
                        help='how long to wait for the first estimate (default 30)')
    parser.add_argument('--separate', action='store_true',
                        help='run each node in a process of its own (default: the three in '
                             'one process, on one executor)')
    parser.add_argument('--lockstep', action='store_true',
                        help='sample k+1 only after the command answering sample k, on a '
                             'published /clock; --duration is then simulated seconds')


def default_config() -> Path:
    """config/default.yaml of the source tree, else of share/joint_observer, else the source path.

    The last is a path that does not exist, so the error that follows names it.
    """
    from joint_observer import resources
    from joint_observer.core.errors import ConfigError

    try:
        return resources.default_config()
    except (ConfigError, OSError):  # OSError: AMENT_PREFIX_PATH unset
        return resources.SOURCE_ROOT / 'config' / 'default.yaml'


def run_folder(out: Path) -> Path:
    """A new folder ``out/demo_<YYYYmmdd_HHMMSS>`` (with a suffix if that second is taken)."""
    stamp = datetime.now().astimezone().strftime('%Y%m%d_%H%M%S')
    for i in range(1, 100):
        folder = out / (f'demo_{stamp}' if i == 1 else f'demo_{stamp}_{i}')
        try:
            folder.mkdir(parents=True)
        except FileExistsError:
            continue
        return folder
    msg = f'{out}: demo_{stamp} and 98 variants exist already'
    raise CliError(msg)


class Progress:
    """One line of progress: rewritten in place on a TTY, a plain line every few s otherwise."""

    def __init__(self, stream: TextIO, duration: float) -> None:
        """Report to ``stream`` about a run of ``duration`` s."""
        self.stream = stream
        self.duration = duration
        self.tty = stream.isatty()
        self.period = 0.2 if self.tty else 2.0
        self.last = -float('inf')

    def update(self, elapsed: float, estimates: int, *, force: bool = False) -> None:
        """Show ``elapsed`` s of the run and the estimates received so far."""
        if not force and elapsed - self.last < self.period:
            return
        self.last = elapsed
        line = f'running {elapsed:5.1f} / {self.duration:g} s, {estimates:7d} estimates received'
        if self.tty:
            self.stream.write(f'\r{line}\x1b[K')
        else:
            self.stream.write(line + '\n')
        self.stream.flush()

    def done(self) -> None:
        """End the in-place line."""
        if self.tty:
            self.stream.write('\n')
            self.stream.flush()


def _until(args: argparse.Namespace, start: float, target: int | None,
           held: Callable[[], int]) -> tuple[float, Callable[[], bool]]:
    """The wall-clock end of the recording, and when it is done (its duration, lockstep's target).

    Lockstep: each topic has its own queue, and on a loaded machine the truth may come
    hundreds of samples after the estimates (what is queued when the graph stops is lost),
    so it is done once ``held()`` (samples with both in the bag) reaches the target and
    LOCKSTEP_EXTRA more (the repeats of sample 0 count too).
    """
    if target is None:
        end = start + args.duration
        return end, lambda: time.monotonic() >= end
    end = start + LOCKSTEP_WALL_PER_S * args.duration + args.startup_timeout
    return end, lambda: held() >= target + LOCKSTEP_EXTRA or time.monotonic() >= end


def _record(graph: Graph, session: RosSession, recorder: Recorder, args: argparse.Namespace,
            stop: threading.Event, target: int | None) -> dict[str, float]:
    """Wait for estimates, then record for the duration (or ``target`` estimates, lockstep).

    Returns the CPU of each process over the run (% of one core), the recorder's (this
    process) included.
    """
    from joint_observer.live.launcher import process_cpu

    def estimates() -> int:
        return recorder.counts.get(ESTIMATES, 0)

    def held() -> int:  # lockstep: samples whose estimate and truth both reached the bag
        return min(estimates(), recorder.counts.get(TRUTH, 0))

    def interrupted() -> bool:
        return stop.is_set()

    def silent() -> list[str]:
        return [t for t in FLOWING if not recorder.counts.get(t)]

    try:
        graph.wait_for(lambda: not silent() or interrupted(), timeout=args.startup_timeout,
                       what='estimates flowing', step=session.spin_once)
    except GraphError as exc:
        msg = f'{exc}\n(no message yet on {", ".join(silent())})'
        raise GraphError(msg) from None
    if interrupted():  # nothing to evaluate yet: end as Ctrl-C does (exit 130)
        raise KeyboardInterrupt
    progress = Progress(sys.stdout, args.duration)
    start = time.monotonic()
    pids = {name: process.pid for name, process in graph.processes.items()}
    cpu0 = {name: process_cpu(pid) for name, pid in pids.items()}
    own0 = time.process_time()
    end, done = _until(args, start, target, held)
    while not done() and not interrupted():
        graph.check()
        recorder.record_for(min(0.05, max(0.0, end - time.monotonic())), stop)
        progress.update(time.monotonic() - start, estimates())
    elapsed = time.monotonic() - start
    wall = max(elapsed, 1e-9)
    cpu = {name: 100.0 * (process_cpu(pid) - cpu0[name]) / wall for name, pid in pids.items()}
    cpu['recorder (demo)'] = 100.0 * (time.process_time() - own0) / wall
    progress.update(min(elapsed, args.duration) if target is None else elapsed, estimates(),
                    force=True)
    progress.done()
    if interrupted():
        print(f'interrupted after {elapsed:.1f} s: stopping and evaluating what was recorded')
    elif target is not None and held() < target:
        print(f'lockstep: {estimates()} of {target} estimates after {elapsed:.1f} s: stopped')
    return cpu


def lockstep_lines(data: RunData, dt: float) -> list[str]:
    """The lab's lines (:func:`~joint_observer.core.closed_loop.lab.lesson_lines`), lockstep run.

    Sample k is the one stamped ``LOCKSTEP_START + k dt``; the first joint is shown.
    """
    import numpy as np

    from joint_observer.core.closed_loop.lab import LabRun, lesson_lines
    from joint_observer.nodes.sim_joint import LOCKSTEP_START

    t0, dt_ns = round(LOCKSTEP_START * 1e9), round(dt * 1e9)
    true, est = data.true, data.estimated
    n = int(min(true.stamp.max(), est.stamp.max()) - t0) // dt_ns + 1
    x, x_hat = np.full((n, 2), np.nan), np.full((n, 2), np.nan)
    for series, out in ((true, x), (est, x_hat)):
        k = (series.stamp - t0) // dt_ns
        ok = (k >= 0) & (k < n)
        out[k[ok], 0] = series.position[ok, 0]
        out[k[ok], 1] = series.velocity[ok, 0]
    empty = np.zeros(n)
    run = LabRun(np.arange(n) * dt, x, x_hat, empty, empty, empty, dt, 0.0)
    return lesson_lines(run)[:LAB_LINES]


def run(args: argparse.Namespace) -> int:
    """Run the demo; 0 when the loop closed and the figures and plot are written, else 1."""
    folder, run_params, cpu = record(args)
    return report(args, folder, run_params, cpu)


def record(args: argparse.Namespace) -> tuple[Path, Path, dict[str, float]]:
    """Run the nodes and record the bag: the run folder, the params the nodes ran with, CPU."""
    from joint_observer.bags import BagWriter
    from joint_observer.core import config
    from joint_observer.live.launcher import NODES, write_lockstep_params, write_params
    from joint_observer.live.recorder import CONTRACT_TYPES, Recorder, ros_session, stop_on_signal
    from joint_observer.offline.verdict import STAMPED

    if not args.duration > 0:
        msg = f'--duration must be > 0 s, found {args.duration:g}'
        raise CliError(msg)
    params = args.config if args.config is not None else default_config()
    for node in ('sim_joint', 'observer', 'controller'):
        config.load(params, node)  # a bad file is refused here, not by a dying node
    sim = config.load(params, 'sim_joint')
    folder = run_folder(args.out)
    bag_path, logs = folder / 'bag', folder / 'logs'
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    print(f'config {params}')
    target = None
    run_params = params
    if args.lockstep:
        run_params = write_lockstep_params(params, folder / 'params.yaml', subscribers=2)
        target = round(args.duration * sim.rate) + 1
        print(f'lockstep: {target} samples on /clock, params {run_params}')
    else:  # the recorder sees the run from its first sample
        run_params = write_params(params, folder / 'params.yaml',
                                  {'sim_joint': {'start_subscribers': 1}})
    nodes = NODES if args.separate else ('loop',)
    with stop_on_signal() as stop, Graph(run_params, log_dir=logs, nodes=nodes) as graph:
        where = 'a process each' if args.separate else 'one process (loop)'
        print(f'nodes sim_joint, observer, controller started in {where} on private '
              f'ROS_DOMAIN_ID={graph.domain_id} (logs in {logs})', flush=True)
        with ros_session(graph.domain_id) as session, BagWriter(bag_path) as bag:
            recorder = Recorder(bag, context=session.context, log_time='send',
                                reliable=args.lockstep)
            session.executor.add_node(recorder)
            for topic, msgtype in {**CONTRACT_TYPES,
                                   STAMPED: 'sensor_msgs/msg/JointState'}.items():
                recorder.record(topic, msgtype)
            cpu = _record(graph, session, recorder, args, stop, target)
            counts = recorder.finish()
            recorder.destroy_node()
        codes = graph.stop_all()
    unclean = {n: c for n, c in codes.items() if c not in (0, None)}
    print('nodes stopped' + (f' (exit codes {unclean}; see {logs})' if unclean else ' cleanly'))
    print('recorded ' + ', '.join(f'{t} {c}' for t, c in counts.items()), flush=True)
    return folder, run_params, cpu


def report(args: argparse.Namespace, folder: Path, params: Path, cpu: dict[str, float]) -> int:
    """The figures, the plot, the lab's lines (lockstep) and the verdict of a recorded run.

    All from the bag's columns, read once
    (:func:`joint_observer.offline.demo_columns.read_demo_bag`).
    """
    from joint_observer.core import config
    from joint_observer.offline.demo_columns import read_demo_bag
    from joint_observer.offline.figures import evaluate_config, format_evaluation
    from joint_observer.offline.plotting import plot_run
    from joint_observer.offline.verdict import judge, write

    bag_path, png_path = folder / 'bag', folder / 'run.png'
    sim = config.load(params, 'sim_joint')
    joints = config.load(params, 'observer').joints
    columns = read_demo_bag(bag_path, joints)
    data = columns.run_data()
    evaluation = evaluate_config(data, params, transient=args.transient)
    print(format_evaluation(evaluation))
    plot_run(data, png_path, evaluation=evaluation)
    if args.lockstep:
        print("the lesson's lab, live through ROS in lockstep (q_true, q_hat from the bag):")
        print('\n'.join(lockstep_lines(data, sim.dt)))  # type: ignore[attr-defined]
    verdict = judge(bag_path, params, lockstep=args.lockstep, send_times=True, nodes_cpu=cpu,
                    columns=columns)
    print('\n'.join(verdict.lines()))
    print(f'bag  {bag_path}')
    print(f'plot {png_path}')
    print(f'verdict {write(verdict, folder / "verdict.json")}')
    if not verdict.closed:
        sys.stderr.write(f'demo: loop not closed: {verdict.cause}\n')
        return 1
    return 0
