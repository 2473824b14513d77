"""A fleet of bags: ``joint-observer replay|tune DIR -o FOLDER``, locally and on a dask cluster.

The fleet: two small generated bags (a bag folder with two joints, a bare .mcap file with
one) and a broken one (a corrupt metadata.yaml). The same summary must come out of one
process, two local processes and a dask LocalCluster of two worker processes.
"""

from __future__ import annotations

import csv
import dataclasses
import os
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from reliability_fixtures import wait_until, write_joint_state_bag

from joint_observer.bags import read_messages
from joint_observer.cli import main
from joint_observer.offline import fleet

T0 = 1_767_225_600 * 1_000_000_000  # ns
SAMPLES = 300
SIGMA = 2e-3  # rad, the generated encoders' noise
REPO = Path(__file__).resolve().parents[1]


def _bag(path: Path, joints: list[str], seed: int) -> Path:
    """A robot's JointState stream at 100 Hz: a seeded random walk plus encoder noise."""
    rng = np.random.default_rng(seed)
    n = len(joints)
    velocity = np.cumsum(rng.normal(0.0, 0.05, (SAMPLES, n)), axis=0)
    position = np.cumsum(velocity, axis=0) * 0.01 + rng.normal(0.0, SIGMA, (SAMPLES, n))
    stamps = T0 + np.arange(SAMPLES, dtype=np.int64) * 10_000_000
    return write_joint_state_bag(path, '/joint_states', stamps, joints, position)


@pytest.fixture(scope='module')
def fleet_dir(tmp_path_factory):
    """robot_a/run1 (a bag folder), robot_b/run2.mcap (a bare file), broken/ (corrupt)."""
    root = tmp_path_factory.mktemp('fleet')
    _bag(root / 'robot_a' / 'run1', ['shoulder', 'elbow'], seed=1)
    single = _bag(root / 'spare', ['wheel'], seed=2)
    (root / 'robot_b').mkdir()
    shutil.copy(next(single.glob('*.mcap')), root / 'robot_b' / 'run2.mcap')
    shutil.rmtree(single)
    (root / 'broken').mkdir()
    (root / 'broken' / 'metadata.yaml').write_text('rosbag2_bagfile_information: [\n')
    (root / 'notes.txt').write_text('not a bag')
    return root


def _summary(out: Path) -> list[dict[str, str]]:
    with (out / 'summary.csv').open(encoding='utf-8', newline='') as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope='module')
def replayed(fleet_dir, tmp_path_factory):
    """The fleet replayed in this process (--jobs 1): the output folder and the exit code."""
    out = tmp_path_factory.mktemp('replayed') / 'out'
    return out, main(['replay', str(fleet_dir), '-o', str(out), '--jobs', '1'])


def test_the_bags_of_a_fleet_are_every_bag_folder_and_bare_file_below_sorted(fleet_dir,
                                                                               tmp_path):
    (fleet_dir / '.hidden').mkdir(exist_ok=True)
    (fleet_dir / '.hidden' / 'x.mcap').write_bytes(b'')
    bags = fleet.find_bags(fleet_dir)
    assert [b.relative_to(fleet_dir).as_posix() for b in bags] == [
        'broken', 'robot_a/run1', 'robot_b/run2.mcap']
    assert [fleet.output_name(fleet_dir, b) for b in bags] == [
        'broken', 'robot_a__run1', 'robot_b__run2']
    assert fleet.find_bags(fleet_dir, exclude=fleet_dir / 'robot_a') == [bags[0], bags[2]]
    assert fleet.is_fleet(fleet_dir)
    assert fleet.is_fleet(REPO / 'bags')
    assert not fleet.is_fleet(REPO / 'bags' / 'lesson_1dof')  # metadata.yaml
    assert not fleet.is_fleet(fleet_dir / 'robot_b')  # one bare bag file: one bag
    assert not fleet.is_fleet(fleet_dir / 'robot_b' / 'run2.mcap')
    assert not fleet.is_fleet(tmp_path / 'nothing')


def test_a_fleet_replay_is_a_row_per_bag_and_joint_the_broken_bag_its_error_exit_1(replayed):
    out, code = replayed
    assert code == 1  # one bag failed, the others ran
    rows = _summary(out)
    assert [(r['bag'], r['joint']) for r in rows] == [
        ('broken', ''), ('robot_a/run1', 'shoulder'), ('robot_a/run1', 'elbow'),
        ('robot_b/run2.mcap', 'wheel')]
    broken = rows[0]
    assert 'metadata.yaml is corrupt' in broken['error']
    assert broken['sigma'] == ''
    for row in rows[1:]:
        assert row['error'] == ''
        assert abs(float(row['sigma']) / SIGMA - 1) < 0.3, row
        assert float(row['q']) > 0
        # the Kalman filter's velocity noise is far below finite differences' sqrt(2) sigma / Ts
        assert 0 < float(row['velocity_std']) < 0.5 * np.sqrt(2) * SIGMA * 100, row
        assert (row['resets'], row['drops']) == ('0', '0')
    for name, joints in (('robot_a__run1', ('shoulder', 'elbow')), ('robot_b__run2', ('wheel',))):
        estimates = list(read_messages(out / name, ['joint_states_estimated']))
        assert len(estimates) == SAMPLES
        assert tuple(estimates[0].msg.name) == joints
        assert '300 samples read, 300 estimates' in (out / f'{name}.txt').read_text()
    assert 'metadata.yaml is corrupt' in (out / 'broken.txt').read_text()
    assert not (out / 'broken').exists()


def test_two_local_processes_give_the_same_summary(replayed, fleet_dir, tmp_path, capsys):
    out = tmp_path / 'out'
    assert main(['replay', str(fleet_dir), '-o', str(out), '--jobs', '2']) == 1
    err = capsys.readouterr().err
    assert 'in 2 local processes' in err
    assert sum('replay [' in line for line in err.splitlines()) == 3  # a line per bag
    assert (out / 'summary.csv').read_text() == (replayed[0] / 'summary.csv').read_text()


def test_a_dask_cluster_of_two_worker_processes_gives_the_same_summary(replayed, fleet_dir,
                                                                       tmp_path, capsys):
    distributed = pytest.importorskip('distributed')
    out = tmp_path / 'out'
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        code = main(['replay', str(fleet_dir), '-o', str(out),
                     '--scheduler', cluster.scheduler_address])
    assert code == 1
    assert 'on the dask cluster at tcp://' in capsys.readouterr().err
    assert (out / 'summary.csv').read_text() == (replayed[0] / 'summary.csv').read_text()


def test_a_fleet_tune_writes_a_params_file_and_a_png_per_bag(fleet_dir, tmp_path, capsys):
    out = tmp_path / 'tuned'
    assert main(['tune', str(fleet_dir), '-o', str(out), '--jobs', '1']) == 1
    rows = _summary(out)
    assert [(r['bag'], r['joint']) for r in rows][1:] == [
        ('robot_a/run1', 'shoulder'), ('robot_a/run1', 'elbow'), ('robot_b/run2.mcap', 'wheel')]
    for row in rows[1:]:
        assert abs(float(row['sigma']) / SIGMA - 1) < 0.3, row
        assert row['resets'] == ''
    for name in ('robot_a__run1', 'robot_b__run2'):
        assert 'observer:' in (out / f'{name}.yaml').read_text()
        assert (out / f'{name}.png').read_bytes()[:4] == b'\x89PNG'
    printed = capsys.readouterr().out
    assert '3 bags, 1 failed' in printed


def test_a_fleet_smooth_writes_the_smoothed_bag_and_png_per_bag(fleet_dir, tmp_path, capsys):
    from joint_observer.bags import read_messages_tolerant

    out = tmp_path / 'smoothed'
    assert main(['smooth', str(fleet_dir), '-o', str(out), '--jobs', '1']) == 1
    rows = _summary(out)
    assert [(r['bag'], r['joint']) for r in rows][1:] == [
        ('robot_a/run1', 'shoulder'), ('robot_a/run1', 'elbow'), ('robot_b/run2.mcap', 'wheel')]
    for row in rows[1:]:
        assert abs(float(row['sigma']) / SIGMA - 1) < 0.3, row
        assert 0 < float(row['velocity_std']) < 1, row
    for name in ('robot_a__run1', 'robot_b__run2'):
        messages, _ = read_messages_tolerant(out / name, ['/joint_states_smoothed'])
        assert len(messages) > 100
        assert (out / f'{name}.png').read_bytes()[:4] == b'\x89PNG'
    assert '3 bags, 1 failed' in capsys.readouterr().out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize(('case', 'expected'), [
    ('no-bags', 'is not a bag and holds no bag'),
    ('empty', 'found an empty folder'),
    ('output-a-file', 'is a file: the output of a fleet is a folder'),
    ('output-not-empty', 'exists already and is not empty'),
    ('no-output', 'a fleet needs -o FOLDER'),
    ('scheduler', 'cannot reach the dask scheduler'),
    ('jobs-0', '--jobs must be >= 1'),
    ('jobs-on-one-bag', '--jobs: for a fleet folder'),
    ('png-on-a-fleet', '--png: for one bag'),
])
def test_bad_fleet_input_is_one_line_and_exit_2(case, expected, fleet_dir, tmp_path, capsys):
    (tmp_path / 'docs').mkdir()
    (tmp_path / 'docs' / 'notes.txt').write_text('no bag here')
    (tmp_path / 'empty').mkdir()
    (tmp_path / 'file.csv').write_text('keep me\n')
    (tmp_path / 'full').mkdir()
    (tmp_path / 'full' / 'mine.txt').write_text('keep me\n')
    fleet_args = [str(fleet_dir), '-o', str(tmp_path / 'new')]
    args = {
        'no-bags': ['replay', str(tmp_path / 'docs'), '-o', str(tmp_path / 'new')],
        'empty': ['tune', str(tmp_path / 'empty'), '-o', str(tmp_path / 'new')],
        'output-a-file': ['replay', str(fleet_dir), '-o', str(tmp_path / 'file.csv'), '--force'],
        'output-not-empty': ['tune', str(fleet_dir), '-o', str(tmp_path / 'full')],
        'no-output': ['replay', str(fleet_dir)],
        'scheduler': ['replay', *fleet_args, '--scheduler', f'tcp://127.0.0.1:{_free_port()}',
                      '--connect-timeout', '1'],
        'jobs-0': ['tune', *fleet_args, '--jobs', '0'],
        'jobs-on-one-bag': ['replay', str(REPO / 'bags' / 'lesson_1dof'), '--jobs', '2'],
        'png-on-a-fleet': ['tune', *fleet_args, '--png', str(tmp_path / 'x.png')],
    }[case]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f'joint-observer {args[0]}: error: '), err
    assert len(err.strip().splitlines()) == 1, err
    assert expected in err, err
    assert (tmp_path / 'file.csv').read_text() == 'keep me\n'
    assert sorted(p.name for p in (tmp_path / 'full').iterdir()) == ['mine.txt']
    assert not (tmp_path / 'new').exists()


def test_without_distributed_the_scheduler_option_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, 'distributed', None)  # import distributed: ImportError
    with pytest.raises(fleet.FleetError, match='pip install dask distributed'):
        fleet.connect('tcp://127.0.0.1:8786', timeout=1.0)


def test_force_replaces_the_outputs_and_keeps_the_rest_of_the_folder(fleet_dir, tmp_path,
                                                                     capsys):
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'mine.txt').write_text('keep me\n')
    (out / 'summary.csv').write_text('old\n')
    (out / 'robot_b__run2.txt').write_text('old\n')
    assert main(['replay', str(fleet_dir), '-o', str(out)]) == 2  # not empty: refused
    assert (out / 'summary.csv').read_text() == 'old\n'
    capsys.readouterr()
    assert main(['replay', str(fleet_dir), '-o', str(out), '--force', '--jobs', '1']) == 1
    assert (out / 'mine.txt').read_text() == 'keep me\n'
    assert (out / 'summary.csv').read_text().startswith('bag,joint,sigma,q,velocity_std,')
    assert 'estimates written to' in (out / 'robot_b__run2.txt').read_text()


# -- a bag's fixed cost: each bag opened once, its metadata read once -------------------------
@pytest.fixture
def counted_opens(monkeypatch):
    """Counts, by path, every open of a file, metadata.yaml load and rosbags Reader open."""
    import io

    from rosbags.rosbag2 import Reader

    from joint_observer.bags import source

    counts: dict[str, int] = {}

    def count(key: str) -> None:
        counts[key] = counts.get(key, 0) + 1

    real_open, real_load, real_reader_open = io.open, source.load_metadata, Reader.open

    def io_open(file, *args, **kwargs):
        if isinstance(file, (str, Path)):
            count(str(Path(file).resolve()))
        return real_open(file, *args, **kwargs)

    def load_metadata(path):
        count(f'metadata {Path(path).resolve()}')
        return real_load(path)

    def reader_open(self):
        count('rosbags Reader.open')
        return real_reader_open(self)

    monkeypatch.setattr(io, 'open', io_open)
    monkeypatch.setattr(source, 'load_metadata', load_metadata)
    monkeypatch.setattr(Reader, 'open', reader_open)
    return counts


def _lesson_fleet(root: Path, n: int) -> Path:
    for i in range(n):
        shutil.copytree(REPO / 'bags' / 'lesson_1dof', root / f'run{i}')
    return root


@pytest.mark.parametrize('command', ['replay', 'smooth', 'tune'])
def test_each_bag_of_a_fleet_is_opened_once_and_its_metadata_read_once(command, tmp_path,
                                                                       counted_opens):
    fleet_dir = _lesson_fleet(tmp_path / 'fleet', 2)
    out = tmp_path / 'out'
    assert main([command, str(fleet_dir), '-o', str(out), '--jobs', '1']) == 0
    for run in ('run0', 'run1'):
        bag = (fleet_dir / run).resolve()
        assert counted_opens.get(str(bag / 'lesson_1dof.mcap')) == 1, counted_opens
        assert counted_opens.get(f'metadata {bag / "metadata.yaml"}') == 1, counted_opens
        assert counted_opens.get(str(bag / 'metadata.yaml')) == 1  # ours; rosbags' reader: none
    assert 'rosbags Reader.open' not in counted_opens
    if command == 'replay':  # the report's figures and comparison, from the columns read
        report = (out / 'run0.txt').read_text()
        assert 'velocity RMSE, estimate vs true' in report
        assert 'against the recorded /joint_states_estimated: 3001 of 3001' in report


# -- stop clean, resume ---------------------------------------------------------------------------
def _outputs(command: str, name: str) -> list[str]:
    """The outputs of a bag of a fleet by ``command``, its report last."""
    return {'replay': [name], 'smooth': [name, f'{name}.png'],
            'tune': [f'{name}.yaml', f'{name}.png']}[command] + [f'{name}.txt']


@pytest.mark.parametrize(('command', 'signum', 'jobs'), [
    ('replay', signal.SIGTERM, 2), ('smooth', signal.SIGINT, 2), ('tune', signal.SIGKILL, 2),
    ('replay', signal.SIGTERM, 1)])
def test_a_fleet_stopped_mid_run_leaves_no_process_and_resumes_to_the_same_summary(
        command, signum, jobs, tmp_path):
    psutil = pytest.importorskip('psutil')
    fleet_dir = _lesson_fleet(tmp_path / 'fleet', 8)
    names = [f'run{i}' for i in range(8)]
    whole = tmp_path / 'whole'
    assert main([command, str(fleet_dir), '-o', str(whole), '--jobs', '1']) == 0

    out = tmp_path / 'out'
    argv = [sys.executable, '-m', 'joint_observer.cli', command, str(fleet_dir), '-o', str(out),
            '--jobs', str(jobs)]
    process = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               text=True)
    try:
        wait_until(lambda: list((out / fleet.STATE).glob('*.json')), 120,
                   'the first bag of the fleet done')
        ours = psutil.Process(process.pid).children(recursive=True)
        if jobs > 1:  # two workers, the forkserver (and the resource tracker)
            assert len(ours) >= 3, ours
        process.send_signal(signum)
        _, err = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    _, alive = psutil.wait_procs(ours, timeout=5)
    assert not alive, f'left after {signal.Signals(signum).name}: {alive}'
    if signum == signal.SIGKILL:
        assert process.returncode == -signal.SIGKILL
    else:
        assert process.returncode == 128 + signum, err
        stopped = [line for line in err.splitlines() if 'stopped by' in line]
        assert len(stopped) == 1, err
        done = int(stopped[0].split(': ')[2].split(' of ')[0])
        assert 1 <= done < 8, err
    assert not (out / 'summary.csv').exists()
    recorded = {p.stem for p in (out / fleet.STATE).glob('*.json')}
    assert recorded < set(names)
    for name in recorded:  # a bag done has all its outputs
        assert all((out / o).exists() for o in _outputs(command, name)), name
    for name in set(names) - recorded:  # a bag not done has no report, the mark of its end
        assert not (out / f'{name}.txt').exists()

    assert main([command, str(fleet_dir), '-o', str(out), '--resume', '--jobs', '2']) == 0
    assert (out / 'summary.csv').read_text() == (whole / 'summary.csv').read_text()
    for name in names:
        assert all((out / o).exists() for o in _outputs(command, name)), name
    if command == 'replay':
        from joint_observer.bags.bulk import read_joint_state_arrays

        for name in names:
            mine, _ = read_joint_state_arrays(out / name, '/joint_states_estimated')
            theirs, _ = read_joint_state_arrays(whole / name, '/joint_states_estimated')
            assert mine.position.tobytes() == theirs.position.tobytes()
            assert mine.velocity.tobytes() == theirs.velocity.tobytes()
    assert not list((out / fleet.STATE).glob('*.partial'))


def test_resume_runs_only_the_bags_not_done(tmp_path, capsys):
    fleet_dir = _lesson_fleet(tmp_path / 'fleet', 3)
    out = tmp_path / 'out'
    assert main(['replay', str(fleet_dir), '-o', str(out), '--jobs', '1']) == 0
    first = (out / 'summary.csv').read_text()
    shutil.rmtree(out / 'run1')  # an output gone: run1 is not done any more
    (out / 'summary.csv').unlink()
    capsys.readouterr()
    assert main(['replay', str(fleet_dir), '-o', str(out), '--jobs', '1', '--resume']) == 0
    err = capsys.readouterr().err
    assert '3 bags under' in err, err
    assert '2 done already (--resume)' in err, err
    assert [line.split(']')[1].split(':')[0].strip() for line in err.splitlines()
            if line.startswith('replay [')] == ['run1']
    assert (out / 'summary.csv').read_text() == first
    assert main(['tune', str(fleet_dir), '-o', str(out), '--jobs', '1', '--resume',
                 '--force']) == 2  # one of them


def test_a_stop_on_a_dask_cluster_cancels_the_fleet_s_tasks(fleet_dir, tmp_path):
    distributed = pytest.importorskip('distributed')
    jobs = fleet.plan('replay', fleet_dir, tmp_path / 'out', {})
    (tmp_path / 'out').mkdir()
    jobs = [dataclasses.replace(job, name=f'{job.name}_{k}')  # more than two workers run at once
            for k in range(4) for job in jobs]

    def stop(_result):
        raise fleet.Stopped(signal.SIGTERM)

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster.scheduler_address) as client:
        with pytest.raises(fleet.Stopped) as stopped:  # (its traceback holds the futures)
            fleet.run_dask(client, 'replay', jobs, done=stop)

        def pending(dask_scheduler):
            return len(dask_scheduler.tasks)

        wait_until(lambda: client.run_on_scheduler(pending) == 0, 30,
                   "the scheduler to forget the fleet's tasks")
        assert stopped.value.signum == signal.SIGTERM


def _estimates(bag: Path) -> tuple[list[int], np.ndarray]:
    """Every estimate of a replayed bag: the log times, and (position..., velocity...) rows."""
    messages = list(read_messages(bag, ['joint_states_estimated']))
    return ([m.log_time for m in messages],
            np.array([[*m.msg.position, *m.msg.velocity] for m in messages]))


def test_a_dask_worker_killed_mid_run_loses_no_bag(replayed, fleet_dir, tmp_path):
    """SIGKILL of a worker process with a bag in hand: the scheduler runs it again elsewhere.

    Every bag is done, with the estimates of the run in this process to the last bit.
    """
    distributed = pytest.importorskip('distributed')
    psutil = pytest.importorskip('psutil')
    out = tmp_path / 'out'
    out.mkdir()
    plain = [job for job in fleet.plan('replay', fleet_dir, out, {}) if job.rel != 'broken']
    jobs = [dataclasses.replace(job, name=f'{job.name}_{k}') for k in range(6) for job in plain]
    killed: list[int] = []

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster.scheduler_address) as client:

        def kill_a_busy_worker(_result: fleet.BagResult) -> None:
            if killed:
                return
            busy = [address for address, keys in client.processing().items() if keys]
            if not busy:  # the last bags are done: nothing left to kill mid-run
                return
            pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

        results = fleet.run_dask(client, 'replay', jobs, done=kill_a_busy_worker)

    assert killed, 'no worker was busy after the first bag: the fleet ran too fast to test'
    assert not psutil.pid_exists(killed[0]) or \
        psutil.Process(killed[0]).status() == psutil.STATUS_ZOMBIE
    assert [r.error for r in results] == [''] * len(jobs)
    first = replayed[0]
    for job in jobs:
        base = job.name.rsplit('_', 1)[0]
        times, values = _estimates(out / job.name)
        local_times, local_values = _estimates(first / base)
        assert times == local_times
        np.testing.assert_array_equal(values, local_values)
