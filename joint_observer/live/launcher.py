"""The three nodes as separate processes on a private ROS domain, for demo, tests and benchmarks.

:class:`Graph` starts ``sim_joint``, ``observer`` and ``controller`` as
``python -m joint_observer.nodes.<name> --ros-args --params-file FILE``, each in its own
process group, with ``ROS_DOMAIN_ID`` set to a domain no other joint_observer run holds
and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, stdout and stderr to ``<log_dir>/<name>.log``.
One node can be stopped, killed, started or restarted by name; a node that exits on its
own (a bad config, a crash) is reported by :meth:`Graph.check` as a :class:`GraphError`
that carries the tail of its log.

Private domains: DDS discovery is machine-wide, so a run claims a ROS_DOMAIN_ID in 1..101
by holding an ``flock`` on ``/tmp/joint_observer-ros-domain-<id>.lock``, the same lock files
``scripts/_venv.sh`` and ``test/conftest.py`` use, so the three never share a domain. The
claim lasts as long as the lock file is open: the Graph holds it and hands it to the node
processes, so it outlives a parent killed with SIGKILL for as long as a node does.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import os
import signal
import site
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from joint_observer.core.errors import JointObserverError
from joint_observer.qos import LOCKSTEP_DEPTH

if TYPE_CHECKING:
    from types import TracebackType

    if sys.version_info >= (3, 11):
        from typing import Self
    else:
        from typing_extensions import Self

NODES: tuple[str, ...] = ('sim_joint', 'observer', 'controller')
#: what lockstep sets on each node, over its params file (launch/demo.launch.py too): the
#: simulator steps on the commands and publishes /clock; the others follow that clock and
#: take every message reliably (one lost would stop the loop). The QoS override names hold
#: the topics' full names: the graph in the root namespace.
#: The publishers keep qos.LOCKSTEP_DEPTH messages, for a reliable recorder that falls behind.
LOCKSTEP_PARAMETERS: dict[str, dict[str, Any]] = {
    'sim_joint': {'lockstep': True,
                  **{f'qos_overrides./{t}.publisher.depth': LOCKSTEP_DEPTH
                     for t in ('joint_states', 'joint_states_true', 'clock')}},
    'observer': {'use_sim_time': True,
                 'qos_overrides./joint_states.subscription.reliability': 'reliable',
                 'qos_overrides./joint_states_estimated.publisher.depth': LOCKSTEP_DEPTH},
    'controller': {'use_sim_time': True,
                   'qos_overrides./joint_states_estimated.subscription.reliability':
                       'reliable',
                   **{f'qos_overrides./{t}.publisher.depth': LOCKSTEP_DEPTH
                      for t in ('effort_commands', 'effort_commands_stamped')}},
}
_CLK_TCK = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100
DOMAIN_LOCK = '/tmp/joint_observer-ros-domain-{}.lock'  # noqa: S108 - shared with _venv.sh
DOMAIN_RANGE = range(1, 102)  # 0 is everyone's default; 101 is the top every RMW maps to ports
LOG_TAIL_LINES = 15
_PR_SET_PDEATHSIG = 1


class GraphError(JointObserverError):
    """A node process could not start, exited on its own, or a condition was not met in time."""


class DomainClaim:
    """A ROS_DOMAIN_ID held by an flock on its lock file until :meth:`release`."""

    def __init__(self, domain_id: int, handle: IO[str] | None) -> None:
        """Wrap a claimed ``domain_id`` and its open, locked lock file (None: not locked)."""
        self.domain_id = domain_id
        self.handle = handle

    @property
    def fd(self) -> int | None:
        """File descriptor of the lock, to pass to child processes."""
        return None if self.handle is None else self.handle.fileno()

    def release(self) -> None:
        """Close the lock file; the kernel drops the lock once no process has it open."""
        if self.handle is not None:
            self.handle.close()
            self.handle = None


def claim_domain(start: int | None = None) -> DomainClaim:
    """Claim a free ROS_DOMAIN_ID in 1..101, trying from ``start`` (default: by pid) upwards.

    Raises:
        GraphError: all 101 domains are held by other joint_observer runs.

    """
    first = (os.getpid() if start is None else start - 1) % len(DOMAIN_RANGE)
    for offset in range(len(DOMAIN_RANGE)):
        domain = DOMAIN_RANGE[(first + offset) % len(DOMAIN_RANGE)]
        try:
            handle = Path(DOMAIN_LOCK.format(domain)).open('a')  # noqa: SIM115 - held
        except OSError:
            continue
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        return DomainClaim(domain, handle)
    msg = (f'no free ROS_DOMAIN_ID: all of {DOMAIN_RANGE.start}..{DOMAIN_RANGE.stop - 1} are held '
           f'by other runs ({DOMAIN_LOCK.format("<id>")}); expected one free')
    raise GraphError(msg)


def process_cpu(pid: int) -> float:
    """CPU seconds (user + system, all threads) process ``pid`` has used; nan if it is gone."""
    try:
        stat = Path(f'/proc/{pid}/stat').read_text(encoding='ascii')
    except OSError:
        return float('nan')
    fields = stat.rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK


def write_params(params_file: str | Path, out: str | Path,
                 changes: Mapping[str, Mapping[str, Any]], note: str = '') -> Path:
    """``params_file`` with ``changes`` ({node: {name: value}}) over it, written to ``out``."""
    import yaml

    from joint_observer.core.config import read_params_file

    sections = read_params_file(params_file)
    merged: dict[str, Any] = {}
    for node in NODES:
        key = next((k for k in sections if k == node or k.endswith(f'/{node}')), f'**/{node}')
        values = {**sections.get(key, {}), **changes.get(node, {})}
        merged['/' + key.lstrip('/')] = {'ros__parameters': values}
    path = Path(out)
    path.write_text(f'# {params_file}{note}, written by joint_observer\n'
                    + yaml.safe_dump(merged, sort_keys=False), encoding='utf-8')
    return path


def write_lockstep_params(params_file: str | Path, out: str | Path, *, subscribers: int = 1
                          ) -> Path:
    """``params_file`` with :data:`LOCKSTEP_PARAMETERS` over it, written to ``out``.

    ``subscribers``: sim_joint's ``lockstep_subscribers`` (2 with a recorder beside the
    observer).
    """
    changes = {node: dict(extra) for node, extra in LOCKSTEP_PARAMETERS.items()}
    changes['sim_joint']['lockstep_subscribers'] = subscribers
    return write_params(params_file, out, changes,
                        ' in lockstep (joint_observer.live.launcher.LOCKSTEP_PARAMETERS)')


def log_tail(path: Path, lines: int = LOG_TAIL_LINES) -> str:
    """The last ``lines`` lines of a log file, indented, or a note that it is empty or missing."""
    try:
        text = path.read_text(encoding='utf-8', errors='replace')
    except OSError:
        return f'    ({path} is missing)'
    tail = text.rstrip().splitlines()[-lines:]
    return '\n'.join(f'    {line}' for line in tail) if tail else f'    ({path} is empty)'


def escalate(process: subprocess.Popen[Any], signals: Iterable[signal.Signals],
             timeout: float) -> int:
    """Send each signal in turn until the process ends, waiting ``timeout`` s after each."""
    for sig in signals:
        if process.poll() is not None:
            break
        with contextlib.suppress(ProcessLookupError):
            process.send_signal(sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            process.wait(timeout)
    return process.wait()


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Ask Linux to SIGTERM the child when the process that started it exits."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def _package_path() -> str | None:
    """The folder holding this joint_observer, unless it is a site-packages one already."""
    root = str(Path(__file__).resolve().parents[2])
    known = {str(Path(p).resolve()) for p in [*site.getsitepackages(), site.getusersitepackages()]}
    return None if root in known else root


class Graph:
    """The nodes of a run as processes on one private ROS domain; use as a context manager.

    Example::

        with Graph('config/default.yaml', log_dir='out/logs') as graph:
            graph.wait_for(lambda: received > 0, timeout=30.0, what='estimates')
            graph.restart('observer')
    """

    def __init__(self, params_file: str | Path, *, domain_id: int | None = None,
                 env: Mapping[str, str] | None = None, log_dir: str | Path,
                 nodes: Iterable[str] = NODES, ros_args: Mapping[str, list[str]] | None = None,
                 module: str = 'joint_observer.nodes.{}') -> None:
        """Prepare a graph; nothing runs before :meth:`start_all` or ``with``.

        Args:
            params_file: ROS 2 params YAML passed to every node (``--params-file``).
            domain_id: the ROS_DOMAIN_ID to use; None claims a free one (see module doc).
            env: extra environment of the node processes, over this process's one.
            log_dir: where ``<name>.log`` of each node is written (created).
            nodes: the node names, which are also the modules under ``module``.
            ros_args: extra ``--ros-args`` arguments per node name (remaps, ``-p`` overrides).
            module: module template of a node, ``{}`` replaced by its name.

        """
        self.params_file = Path(params_file)
        if not self.params_file.is_file():
            msg = f'params file {self.params_file} does not exist; expected a ROS 2 params YAML'
            raise GraphError(msg)
        self.nodes = tuple(nodes)
        self.log_dir = Path(log_dir)
        self.ros_args = dict(ros_args or {})
        self.module = module
        self._extra_env = dict(env or {})
        self._requested_domain = domain_id
        self._claim: DomainClaim | None = None
        self.processes: dict[str, subprocess.Popen[bytes]] = {}
        self._stopping: set[str] = set()

    # -- domain and environment --------------------------------------------------------------
    @property
    def domain_id(self) -> int:
        """The graph's ROS_DOMAIN_ID (claimed on first use when none was given)."""
        if self._requested_domain is not None:
            return self._requested_domain
        if self._claim is None:
            self._claim = claim_domain()
        return self._claim.domain_id

    @property
    def env(self) -> dict[str, str]:
        """The environment of the node processes; use it for anything joining this graph."""
        env = {**os.environ, **self._extra_env, 'ROS_DOMAIN_ID': str(self.domain_id),
               'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1',
               'RCUTILS_COLORIZED_OUTPUT': '0'}
        env.pop('ROS_LOCALHOST_ONLY', None)  # deprecated in Jazzy; the range above rules
        # 2x2 matrices: BLAS threads only cost time, a lot with three nodes on few cores
        env.setdefault('OPENBLAS_NUM_THREADS', '1')
        package = _package_path()
        if package is not None:
            env['PYTHONPATH'] = os.pathsep.join(p for p in (package, env.get('PYTHONPATH')) if p)
        return env

    def command(self, name: str) -> list[str]:
        """The command line that runs node ``name``."""
        self._require_known(name)
        return [sys.executable, '-m', self.module.format(name), '--ros-args',
                '--params-file', str(self.params_file), *self.ros_args.get(name, [])]

    def log_path(self, name: str) -> Path:
        """The log file of node ``name`` (stdout and stderr)."""
        return self.log_dir / f'{name}.log'

    # -- one node ----------------------------------------------------------------------------
    def start(self, name: str) -> None:
        """Start node ``name``; GraphError if it runs already."""
        self._require_known(name)
        if self.running(name):
            msg = f'node {name} is running already (pid {self.processes[name].pid}); stop it first'
            raise GraphError(msg)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        command = self.command(name)
        env = self.env
        fds = () if self._claim is None or self._claim.fd is None else (self._claim.fd,)
        with self.log_path(name).open('ab') as log:
            log.write(f'--- {time.strftime("%Y-%m-%d %H:%M:%S")} ROS_DOMAIN_ID={self.domain_id} '
                      f'{" ".join(command)}\n'.encode())
            log.flush()
            try:
                self.processes[name] = subprocess.Popen(  # noqa: S603 - our own interpreter
                    command, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                    env=env, start_new_session=True, pass_fds=fds,
                    preexec_fn=_die_with_parent if sys.platform == 'linux' else None)  # noqa: PLW1509
            except OSError as exc:
                msg = f'cannot start node {name} ({" ".join(command)}): {exc}'
                raise GraphError(msg) from exc
        self._stopping.discard(name)

    def running(self, name: str) -> bool:
        """Whether node ``name`` has a live process."""
        process = self.processes.get(name)
        return process is not None and process.poll() is None

    def stop(self, name: str, timeout: float = 5.0) -> int | None:
        """Stop node ``name``: SIGINT, then SIGTERM and SIGKILL after ``timeout`` s each.

        Returns the exit code (negative: the signal that ended it), None if it never ran.
        """
        process = self.processes.get(name)
        if process is None:
            return None
        self._stopping.add(name)
        return escalate(process, (signal.SIGINT, signal.SIGTERM, signal.SIGKILL), timeout)

    def kill(self, name: str) -> int | None:
        """SIGKILL node ``name`` at once (a crash, for fault tests); returns its exit code."""
        process = self.processes.get(name)
        if process is None:
            return None
        self._stopping.add(name)
        with contextlib.suppress(ProcessLookupError):
            process.kill()
        return process.wait()

    def restart(self, name: str, timeout: float = 5.0) -> int | None:
        """Stop node ``name`` (if running) and start it again; returns the old exit code."""
        code = self.stop(name, timeout)
        self.start(name)
        return code

    # -- all nodes ---------------------------------------------------------------------------
    def start_all(self) -> None:
        """Start every node."""
        for name in self.nodes:
            self.start(name)

    def stop_all(self, timeout: float = 5.0) -> dict[str, int | None]:
        """Stop every node, all at once: SIGINT to each, then wait; returns the exit codes."""
        live = [n for n in self.nodes if self.running(n)]
        for name in live:
            self._stopping.add(name)
            with contextlib.suppress(ProcessLookupError):
                self.processes[name].send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout
        for name in live:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.processes[name].wait(max(0.0, deadline - time.monotonic()))
        return {name: escalate(self.processes[name], (signal.SIGTERM, signal.SIGKILL), timeout)
                if name in self.processes else None for name in self.nodes}

    def check(self) -> None:
        """Raise GraphError, with its log tail, if a node exited without being stopped."""
        for name in self.nodes:
            process = self.processes.get(name)
            if process is None or name in self._stopping:
                continue
            code = process.poll()
            if code is not None:
                msg = (f'node {name} exited early with code {code}; last lines of '
                       f'{self.log_path(name)}:\n{log_tail(self.log_path(name))}')
                raise GraphError(msg)

    def wait_for(self, condition: Callable[[], bool], *, timeout: float, what: str,
                 step: Callable[[], object] | None = None) -> None:
        """Call ``step`` (e.g. an executor's spin_once) until ``condition()`` or ``timeout`` s.

        Raises:
            GraphError: a node exited meanwhile, or the time ran out; the message has
                the tail of every node's log.

        """
        deadline = time.monotonic() + timeout
        while not condition():
            self.check()
            if time.monotonic() > deadline:
                logs = '\n'.join(f'  {n} ({self.log_path(n)}):\n{log_tail(self.log_path(n))}'
                                 for n in self.nodes)
                msg = (f'no {what} within {timeout:g} s (ROS_DOMAIN_ID={self.domain_id}); '
                       f'node logs:\n{logs}')
                raise GraphError(msg)
            if step is None:
                time.sleep(0.05)
            else:
                step()

    def close(self) -> dict[str, int | None]:
        """Stop every node and release the domain; returns the exit codes."""
        try:
            return self.stop_all()
        finally:
            if self._claim is not None:
                self._claim.release()
                self._claim = None

    def __enter__(self) -> Self:
        """Claim the domain and start every node."""
        try:
            self.start_all()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Stop every node and release the domain."""
        self.close()

    def _require_known(self, name: str) -> None:
        if name not in self.nodes:
            msg = f'unknown node {name!r}; expected one of {", ".join(self.nodes)}'
            raise GraphError(msg)
