"""Demo at length: the post-run phase (figures, PNG, verdict) of `joint-observer demo` by duration.

For each ``--durations`` (s; default 60 and 600, --quick 5), :func:`demo_post_run` runs
``joint-observer demo --duration D`` as a user runs it (its own process, its own private
ROS domain) and times its post-run phase from its output: from the ``recorded ...`` line
(the nodes stopped, the bag closed) to the process's exit, with the process's peak RSS
(wait4). Then :func:`post_run_of` reruns the post-run alone on the recorded folder in a
fresh process that has imported what the demo has by then (the nodes' configs, the
launcher), with its CPU time: the figure that does not depend on the machine's load.

``--folders F ...``: only :func:`post_run_of` on run folders recorded before (the live loop
takes its duration in wall time; a folder from ``--record-only`` or from the demo itself).
``--synthetic S ...``: :func:`post_run_of` on folders of S seconds at exactly 1 kHz written
from the lesson's lab loop (:func:`synthetic`), no live loop at all.
``--record-only``: record the folders of ``--durations`` (no post-run) and print them.
``--code DIR``: run the post-run with the joint_observer package under DIR (e.g.
``git archive <commit> | tar -x -C DIR``): the same folders before and after a change.

Each row: duration, samples recorded (estimates), post-run wall (s), its CPU (s), peak RSS
(MB), the load average at its start, and the post-run's wall per 1000 samples.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from _common import REPO_ROOT, figure, header, parser

#: the child that runs the post-run of one folder and prints one JSON line
_POST_RUN = r"""
import argparse, json, os, resource, sys, time
from pathlib import Path
import joint_observer.core.config, joint_observer.live.launcher  # what the demo holds by then
from joint_observer.cli import demo
folder = Path(sys.argv[1])
cpu_file = folder / 'cpu.json'
cpu = json.loads(cpu_file.read_text()) if cpu_file.is_file() else {}
args = argparse.Namespace(transient=1.0, lockstep=False)  # the bench records free-running
wall, used = time.monotonic(), time.process_time()
with open(os.devnull, 'w') as quiet:
    stdout, sys.stdout = sys.stdout, quiet
    try:
        code = demo.report(args, folder, folder / 'params.yaml', cpu)
    finally:
        sys.stdout = stdout
print(json.dumps({'exit': code, 'post_run_s': time.monotonic() - wall,
                  'cpu_s': time.process_time() - used,
                  'peak_rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""

#: the child that records a demo folder without its post-run
_RECORD = r"""
import argparse, json, sys
from joint_observer.cli import demo
parser = argparse.ArgumentParser()
demo.add_arguments(parser)
folder, _, cpu = demo.record(parser.parse_args(sys.argv[1:]))
(folder / 'cpu.json').write_text(json.dumps(cpu))
print(f'folder {folder}')
"""


def _env(code: Path | None = None) -> dict[str, str]:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    if code is not None:
        env['PYTHONPATH'] = os.pathsep.join([str(code), env.get('PYTHONPATH', '')])
    return env


def _samples(folder: Path) -> int:
    """Estimates in the folder's bag (its metadata.yaml)."""
    import yaml

    meta = yaml.safe_load((folder / 'bag' / 'metadata.yaml').read_text(encoding='utf-8'))
    for topic in meta['rosbag2_bagfile_information']['topics_with_message_count']:
        if topic['topic_metadata']['name'] == '/joint_states_estimated':
            return int(topic['message_count'])
    return 0


def post_run_of(folder: Path, *, code: Path | None = None) -> dict[str, Any]:
    """The post-run of a recorded demo folder in a fresh process: wall, CPU, peak RSS."""
    load = os.getloadavg()[0]
    done = subprocess.run([sys.executable, '-c', _POST_RUN, str(folder.resolve())],  # noqa: S603 - our interpreter
                          cwd=code or REPO_ROOT, env=_env(code), capture_output=True, text=True,
                          check=False)
    if done.returncode not in (0, 1) or not done.stdout.strip():
        msg = f'post-run of {folder} failed ({done.returncode}): {done.stderr[-2000:]}'
        raise RuntimeError(msg)
    row = json.loads(done.stdout.strip().splitlines()[-1])
    return {**row, 'folder': str(folder), 'samples': _samples(folder), 'load': load}


def record(duration_s: float, out: Path) -> Path:
    """Record a demo folder of ``duration_s`` seconds without its post-run."""
    done = subprocess.run([sys.executable, '-c', _RECORD, '--duration', f'{duration_s:g}',  # noqa: S603 - ours
                           '--out', str(out)], cwd=REPO_ROOT, env=_env(), capture_output=True,
                          text=True, check=False)
    lines = [line for line in done.stdout.splitlines() if line.startswith('folder ')]
    if done.returncode or not lines:
        msg = f'recording {duration_s:g} s failed ({done.returncode}): {done.stderr[-2000:]}'
        raise RuntimeError(msg)
    return Path(lines[-1].split(' ', 1)[1])


def synthetic(seconds: float, out: Path) -> Path:
    """A demo folder from the lesson's lab loop at 1 kHz (``run_lab``, seeded).

    The demo's topics as its recorder logs them (send-time log times a few hundred us after
    the stamps), every command the law's, and config/default.yaml as the params: a run of
    exactly ``seconds`` at 1 kHz however loaded the machine is, without the live loop.
    """
    import shutil

    import numpy as np

    from joint_observer.bags.bulk import RawMessages, encode_joint_states, write_raw_bag
    from joint_observer.cdr import Float64MultiArrayEncoder
    from joint_observer.core.closed_loop.lab import run_lab

    lab = run_lab(steps=round(seconds * 1000))
    T = len(lab.t)
    stamps = 10**9 + np.arange(T, dtype=np.int64) * 1_000_000
    applied = np.concatenate([[0.0], lab.u[:-1]])[:, None]
    template = np.frombuffer(Float64MultiArrayEncoder(1).encode([0.0]), np.uint8)
    commands = np.tile(template, (T, 1))
    commands[:, -8:] = lab.u.astype('<f8').view(np.uint8).reshape(T, 8)
    size = template.shape[0]

    def topic(log_offset: int, *data: tuple[bytes, object]) -> RawMessages:
        return RawMessages(stamps + log_offset, *data)

    folder = out / f'synthetic_{seconds:g}s'
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    shutil.copy(REPO_ROOT / 'config' / 'default.yaml', folder / 'params.yaml')
    joint_state = 'sensor_msgs/msg/JointState'
    write_raw_bag(folder / 'bag', {
        '/joint_states': (joint_state, topic(200_000, *encode_joint_states(
            ['joint1'], stamps, lab.y[:, None], None, applied))),
        '/joint_states_true': (joint_state, topic(100_000, *encode_joint_states(
            ['joint1'], stamps, lab.x[:, :1], lab.x[:, 1:]))),
        '/joint_states_estimated': (joint_state, topic(400_000, *encode_joint_states(
            ['joint1'], stamps, lab.x_hat[:, :1], lab.x_hat[:, 1:]))),
        '/effort_commands': ('std_msgs/msg/Float64MultiArray', topic(
            500_000, commands.reshape(-1), np.arange(T + 1, dtype=np.int64) * size)),
        '/effort_commands_stamped': (joint_state, topic(500_001, *encode_joint_states(
            ['joint1'], stamps, np.zeros((T, 1)), np.zeros((T, 1)), lab.u[:, None],
            frame_id='ok')))})
    return folder


def demo_post_run(duration_s: float, out: Path | None = None) -> dict[str, Any]:
    """``joint-observer demo --duration duration_s`` as a user runs it: its post-run phase.

    Returns the duration, the run folder, the samples recorded, ``post_run_s`` (wall from the
    ``recorded`` line to the exit), ``peak_rss_mb`` of the demo process, its exit code and
    the load average at the start; then ``alone``: :func:`post_run_of` the same folder.
    """
    out = out or Path(f'/tmp/joint_observer_demo_length_{os.getpid()}')  # noqa: S108 - bench scratch
    load = os.getloadavg()[0]
    start = time.monotonic()
    child = subprocess.Popen([sys.executable, '-m', 'joint_observer.cli', 'demo', '--duration',  # noqa: S603 - ours
                              f'{duration_s:g}', '--out', str(out)], cwd=REPO_ROOT, env=_env(),
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert child.stdout is not None  # piped above
    stopped = None
    folder = None
    for line in child.stdout:
        if line.startswith('recorded ') and stopped is None:
            stopped = time.monotonic()
        if line.startswith('bag  '):
            folder = Path(line.split(None, 1)[1].strip()).parent
    _, status, usage = os.wait4(child.pid, 0)
    end = time.monotonic()
    if stopped is None or folder is None:
        msg = f'demo --duration {duration_s:g} did not get to its figures (status {status})'
        raise RuntimeError(msg)
    return {'duration_s': duration_s, 'folder': str(folder), 'samples': _samples(folder),
            'post_run_s': end - stopped, 'wall_s': end - start,
            'peak_rss_mb': usage.ru_maxrss / 1024, 'exit': os.waitstatus_to_exitcode(status),
            'load': load, 'alone': post_run_of(folder)}


def _row(label: str, row: dict[str, Any]) -> None:
    per = 1000.0 * row['post_run_s'] / max(row['samples'], 1)
    cpu = f", CPU {row['cpu_s']:.1f} s" if 'cpu_s' in row else ''
    figure(f'{label}: post-run wall', float(row['post_run_s']), 's',
           f"{row['samples']} estimates{cpu}, peak RSS {row['peak_rss_mb']:.0f} MB, "
           f"{per:.2f} s per 1000 estimates, load {row['load']:.1f}")


def main() -> None:
    """The post-run by length (module docstring)."""
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--durations', type=float, nargs='+', help='demo durations (s)')
    p.add_argument('--folders', type=Path, nargs='+', help='recorded run folders only')
    p.add_argument('--record-only', action='store_true', help='record the durations, no post-run')
    p.add_argument('--synthetic', type=float, nargs='+', metavar='S',
                   help="post-run alone on demo folders of S s from the lesson's lab at 1 kHz")
    p.add_argument('--code', type=Path, help='the joint_observer package under this directory')
    p.add_argument('--out', type=Path, default=Path('/tmp/joint_observer_demo_length'))  # noqa: S108
    args = p.parse_args()
    durations = args.durations or ([5.0] if args.quick else [60.0, 600.0])
    header('demo at length: the post-run phase (figures, PNG, verdict)')
    if args.code is not None:
        print(f'post-run code: {args.code}')
    if args.synthetic:
        args.folders = [synthetic(seconds, args.out) for seconds in args.synthetic]
    if args.folders:
        for folder in args.folders:
            _row(f'{folder.name} (alone)', post_run_of(folder, code=args.code))
        return
    for duration in durations:
        if args.record_only:
            print(f'{duration:g} s recorded in {record(duration, args.out)}', flush=True)
            continue
        row = demo_post_run(duration, args.out)
        _row(f'demo --duration {duration:g}', row)
        _row(f'demo --duration {duration:g} (alone)', row['alone'])


if __name__ == '__main__':
    main()
