"""The ``joint-observer`` command: one subcommand per module, imported only when used.

Each subcommand module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. Errors of the package, bad files and bad arguments end in one
line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# one BLAS thread, as the nodes (joint_observer.nodes: its docstring): before numpy. The
# offline commands' vectors are long, but on a shared machine OpenBLAS's threads spin: a
# dot of two 100 000-float slices cost 8 ms of CPU with them and 20 us without
import joint_observer.nodes  # noqa: F401 - for the environment it sets
from joint_observer.core.errors import JointObserverError

#: subcommand name -> module under joint_observer.cli
SUBCOMMANDS = {
    'lab': 'lab',
    'analyze': 'analyze',
    'demo': 'demo',
    'record': 'record',
    'record-scenario': 'record_scenario',
    'replay': 'replay',
    'tune': 'tune',
    'smooth': 'smooth',
    'play': 'play',
    'plot': 'plot',
    'info': 'info',
    'params': 'params',
    'compile': 'compile',
}

EXIT_USAGE = 2


class CliError(JointObserverError):
    """A command-line problem reported as one line and exit code 2."""


def _load(name: str):  # noqa: ANN202 - a module
    return importlib.import_module(f'joint_observer.cli.{SUBCOMMANDS[name]}')


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    """Build the parser, importing only the subcommand that argv asks for."""
    parser = argparse.ArgumentParser(
        prog='joint-observer',
        description='Joint position and velocity estimation from noisy encoders.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    wanted = next((a for a in argv if not a.startswith('-')), None)
    for name in SUBCOMMANDS:
        if name == wanted:
            module = _load(name)
            child = sub.add_parser(name, help=module.HELP, description=module.HELP)
            module.add_arguments(child)
            child.set_defaults(run=module.run)
        else:
            sub.add_parser(name, help=_help_line(name), add_help=False)
    return parser


def _help_line(name: str) -> str:
    try:
        return str(_load(name).HELP)
    except ImportError:
        return '(not available)'


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``joint-observer``; returns the process exit code."""
    args_in = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(args_in)
    args = parser.parse_args(args_in)
    try:
        return int(args.run(args) or 0)
    except BrokenPipeError:  # the reader went away (| head): not an error of ours
        sys.stderr.close()
        return 0
    except (JointObserverError, OSError) as exc:
        print(f'joint-observer {args.command}: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
