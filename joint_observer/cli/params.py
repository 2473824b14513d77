"""``joint-observer params``: every node parameter from the core schema, as Markdown tables."""

from __future__ import annotations

import argparse

HELP = ('list the parameters of sim_joint, observer, controller and velocity_filler '
        '(Markdown tables)')
#: the nodes with a parameter schema, in the README's order
NODES = ('sim_joint', 'observer', 'controller', 'velocity_filler')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Optional node names."""
    parser.add_argument('nodes', nargs='*', choices=[*NODES, []],
                        help='nodes to list (default: all)')


def markdown(node: str) -> str:
    """The Markdown table of one node's parameters."""
    from joint_observer.core.config import SCHEMAS

    rows = [f'### {node}', '', '| name | type | default | allowed | description |',
            '|---|---|---|---|---|']
    for p in SCHEMAS[node]:
        ro = ' (read-only while running)' if p.read_only else ''
        rows.append(f'| `{p.name}` | {p.kind} | `{p.default!r}` | {p.allowed()} | '
                    f'{p.description}{ro} |')
    return '\n'.join(rows)


def run(args: argparse.Namespace) -> int:
    """Print the tables."""
    nodes = args.nodes or list(NODES)
    print('\n\n'.join(markdown(n) for n in nodes))
    return 0
