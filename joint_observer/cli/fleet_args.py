"""The fleet side of a bag command: ``joint-observer replay|tune DIR -o FOLDER``.

Not a subcommand: the options and the run that replay and tune share when their BAG is a
fleet folder (:mod:`joint_observer.offline.fleet` says what one is and what each row holds).
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING, Any

from joint_observer.cli import CliError

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence

    from joint_observer.offline.fleet import BagResult

#: the options that only a fleet takes
FLEET_OPTIONS = ('jobs', 'scheduler', 'resume')
BAG_HELP = ('rosbag2 bag directory or .mcap/.db3 file; or a fleet folder DIR: a folder with no '
            'metadata.yaml and not exactly one .mcap/.db3 file of its own, whose subfolders '
            'hold bags (every folder below with a metadata.yaml, every bare .mcap/.db3 file), '
            'each run in parallel, -o then a folder')


def add_fleet_arguments(parser: argparse.ArgumentParser, *, examples: str) -> None:
    """--jobs, --scheduler, --connect-timeout, and the command's examples as the epilog."""
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = examples
    group = parser.add_argument_group('a fleet of bags (BAG a fleet folder)', textwrap.fill(
        '-o is then a folder: the outputs of each bag named after its path relative to DIR '
        '(robot1/run2 -> robot1__run2), its report NAME.txt, and summary.csv, a row per bag '
        'and joint (identified noise, velocity std, resets, drops) or per bag that failed, '
        'with its error; an -o folder that is not empty needs --force or --resume. Each '
        "bag's outputs appear whole once it is done. Progress: a line on stderr per "
        'finished bag. SIGTERM or SIGINT (Ctrl-C) stops the workers and exits 143 or 130, '
        'saying how many bags were done. Exit 1 if a bag failed, 2 for bad input.',
        width=78))
    group.add_argument('--jobs', type=int, metavar='N',
                       help='bags at once in local processes (default: the CPU count); '
                       '1 runs them one after the other in this process')
    group.add_argument('--scheduler', metavar='ADDRESS',
                       help='run the bags on the dask.distributed cluster whose scheduler is '
                       'at ADDRESS (tcp://host:8786) instead of local processes; every worker '
                       'must read the bags at the same absolute paths as here (a file system '
                       'they share) '
                       'and have joint_observer installed; needs pip install dask distributed')
    group.add_argument('--connect-timeout', type=float, default=10.0, metavar='S',
                       help='seconds to wait for the --scheduler (default: 10)')
    group.add_argument('--resume', action='store_true', default=None,
                       help='finish a fleet stopped before its end into the same -o folder: '
                       'the bags done already (by the same command and options) are not run '
                       'again, the others are (those that failed too), and summary.csv has '
                       'every bag')


def maybe_fleet(command: str, args: argparse.Namespace, options: Mapping[str, Any], *,
                single_only: Sequence[str] = ()) -> int | None:
    """Run ``command`` on the fleet folder ``args.bag``; None if it is one bag.

    One bag refuses the fleet's options; a fleet refuses ``single_only`` (option names).
    """
    from joint_observer.offline.fleet import is_fleet

    if not is_fleet(args.bag):
        given = [f'--{name}' for name in FLEET_OPTIONS if getattr(args, name) is not None]
        if given:
            msg = f'{" and ".join(given)}: for a fleet folder, and {args.bag} is one bag'
            raise CliError(msg)
        return None
    if given := [f'--{name}' for name in single_only if getattr(args, name) is not None]:
        msg = f'{" and ".join(given)}: for one bag, and {args.bag} is a fleet folder'
        raise CliError(msg)
    return run_fleet(command, args, options)


def run_fleet(command: str, args: argparse.Namespace, options: Mapping[str, Any]) -> int:
    """Every bag of the fleet folder ``args.bag`` through ``command``; 1 if one failed.

    Stopped by SIGTERM or SIGINT: 128 + the signal's number, no summary.
    """
    import os
    import signal

    from joint_observer.offline import fleet

    jobs = fleet.plan(command, args.bag, args.output, options)
    if args.output is None:
        msg = f'a fleet needs -o FOLDER for its outputs and {fleet.SUMMARY} ({len(jobs)} bags)'
        raise CliError(msg)
    if args.jobs is not None and args.scheduler is not None:
        msg = '--jobs is for local processes and --scheduler for a dask cluster: one of them'
        raise CliError(msg)
    workers = args.jobs if args.jobs is not None else os.cpu_count() or 1
    if workers < 1:
        msg = f'--jobs must be >= 1, found {workers}'
        raise CliError(msg)
    if args.resume and args.force:
        msg = ('--resume keeps the bags done and --force replaces every output: one of them')
        raise CliError(msg)
    out = Path(args.output)
    fleet.check_output(out, force=args.force, resume=bool(args.resume))
    client = (None if args.scheduler is None
              else fleet.connect(args.scheduler, timeout=args.connect_timeout))
    out.mkdir(parents=True, exist_ok=True)
    finished = {job.name: fleet.finished(command, job) for job in jobs} if args.resume else {}
    skipped = {name: result for name, result in finished.items() if result is not None}
    todo = [job for job in jobs if job.name not in skipped]
    where = (f'on the dask cluster at {args.scheduler}' if client is not None
             else 'in this process' if workers == 1 or len(todo) <= 1
             else f'in {min(workers, len(todo))} local processes')
    again = f', {len(skipped)} done already (--resume)' if args.resume else ''
    print(f'{command}: {len(jobs)} bags under {args.bag}{again}, {where}', file=sys.stderr)
    progress = _Progress(command, len(jobs), len(skipped))
    try:
        # SIGINT too: a process started in the background by a shell inherits it ignored
        with fleet.stopping(signal.SIGTERM, signal.SIGINT):
            if not todo:
                ran = []
            elif client is None:
                ran = fleet.run_local(command, todo, workers=workers, done=progress)
            else:
                with client:
                    ran = fleet.run_dask(client, command, todo, done=progress)
    except (fleet.Stopped, KeyboardInterrupt) as stop:
        signum = stop.signum if isinstance(stop, fleet.Stopped) else signal.SIGINT
        # done as --resume will see them: a worker records its bag before this process hears
        done = sum(fleet.finished(command, job) is not None for job in jobs)
        print(f'{command}: stopped by {signal.Signals(signum).name}: {done} of '
              f'{len(jobs)} bags done, their outputs in {out}; no {fleet.SUMMARY} written '
              '(run the same command with --resume to do the others)', file=sys.stderr)
        return 128 + int(signum)
    by_name = {**skipped, **{r.name: r for r in ran}}
    return _report([by_name[job.name] for job in jobs], out)


class _Progress:
    """A line on stderr per finished bag: how many are done, its name, how it went."""

    def __init__(self, command: str, total: int, done: int = 0) -> None:
        self.command, self.total, self.done = command, total, done

    def __call__(self, result: BagResult) -> None:
        self.done += 1
        how = (f'failed: {result.error}' if result.error
               else f'{len(result.rows)} joints, {result.seconds:.1f} s')
        print(f'{self.command} [{self.done}/{self.total}] {result.name}: {how}', file=sys.stderr)


def _report(results: Sequence[BagResult], out: Path) -> int:
    """Write summary.csv, print the table and the tally; 1 if a bag failed, else 0."""
    from joint_observer.offline.fleet import format_table, write_summary

    path = write_summary(results, out)
    print(format_table(results))
    failures = sum(1 for r in results if r.error)
    print(f'{len(results)} bags, {failures} failed: outputs and {path.name} in {out}')
    return 1 if failures else 0
