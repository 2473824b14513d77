"""Tune's answers against another version's, in standard errors, on bags/ and a long log.

Each bag (default: every bag of bags/; ``--log DIR`` adds one, e.g. the hour of
:mod:`offline_scale`) is tuned with ``tune_stream`` (white acceleration) by this checkout's
code and by ``--before SRC``'s (a source tree holding a ``joint_observer`` package, e.g. a
``git archive`` of main), each in a process of its own (``PYTHONPATH``). Per joint: the
difference of ln q and of ln sigma over the larger of the two standard errors of ln q
(``se_log_q``) and of ln sigma (``se_log_sigma``), and that of d and b over the larger of
their standard errors, as a markdown table, then the worst of them and each side's seconds
of ``tune_stream`` per bag.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import REPO_ROOT, figure, header, parser

FIELDS = ('name', 'q', 'sigma', 'se_log_q', 'se_log_sigma', 'damping', 'gain', 'se_damping',
          'se_gain')
#: (value, its standard error, compared in logs)
COMPARED = (('q', 'se_log_q', True), ('sigma', 'se_log_sigma', True),
            ('damping', 'se_damping', False), ('gain', 'se_gain', False))


def dump(out: Path, bags: list[str]) -> None:
    """Tune each bag with the joint_observer of PYTHONPATH; write the answers to ``out``."""
    import time

    sys.path.insert(0, os.environ['PYTHONPATH'])  # before the checkout _common put first

    from joint_observer.offline.streams import read_joint_stream
    from joint_observer.offline.tuning import tune_stream

    answers = {}
    for bag in bags:
        stream = read_joint_stream(bag, None)
        t0 = time.perf_counter()
        tunings = tune_stream(stream)
        answers[bag] = {'seconds': time.perf_counter() - t0,
                        'joints': [{k: getattr(t, k) for k in FIELDS} for t in tunings]}
    out.write_text(json.dumps(answers), encoding='utf-8')


def answers(source: Path, bags: list[str], out: Path) -> dict[str, dict]:
    """The answers of the code at ``source`` (a process with PYTHONPATH=source)."""
    env = dict(os.environ, PYTHONPATH=str(source))
    subprocess.run([sys.executable, __file__, '--dump', str(out), *bags], env=env,  # noqa: S603 - our own interpreter and code
                   check=True)
    result: dict[str, dict] = json.loads(out.read_text(encoding='utf-8'))
    return result


def cell(a: dict, b: dict, value: str, se: str, log: bool) -> tuple[str, float]:
    """The table's cell and the difference in standard errors (0 where not compared)."""
    x, y = a[value], b[value]
    if x is None and y is None:
        return '-', 0.0
    if x is None or y is None:
        return f'only one: {x} / {y}', math.inf
    if log and not (x > 0 and y > 0):
        return ('0' if x == y else f'{x:.3g} / {y:.3g}'), (0.0 if x == y else math.inf)
    diff = abs(math.log(x) - math.log(y)) if log else abs(x - y)
    errors = [e for e in (a[se], b[se]) if e is not None]
    if not errors or max(errors) == 0:
        return ('equal' if diff == 0 else f'{diff:.2g}, no se'), (0.0 if diff == 0 else math.inf)
    z = diff / max(errors)
    return f'{z:.2g}', z


def main() -> None:
    """Tune the bags with both versions and print the agreement table."""
    if len(sys.argv) > 2 and sys.argv[1] == '--dump':  # the child: one version's answers
        dump(Path(sys.argv[2]), sys.argv[3:])
        return
    p = parser(__doc__.splitlines()[0])
    p.add_argument('--before', type=Path, required=True, help='the source tree to compare with')
    p.add_argument('--log', type=Path, action='append', default=[], help='a bag to add')
    args = p.parse_args()
    header('tune agreement: this checkout against --before, in standard errors')
    bags = sorted(str(b) for b in (REPO_ROOT / 'bags').iterdir() if b.is_dir())
    bags = (bags[:2] if args.quick else bags) + [str(log) for log in args.log]
    with tempfile.TemporaryDirectory() as tmp:
        before = answers(args.before.resolve(), bags, Path(tmp) / 'before.json')
        after = answers(REPO_ROOT, bags, Path(tmp) / 'after.json')
    rows, worst = [], 0.0
    for bag in bags:
        for a, b in zip(before[bag]['joints'], after[bag]['joints'], strict=True):
            cells = [cell(a, b, *c) for c in COMPARED]
            worst = max([worst, *(z for _, z in cells)])
            rows.append(f"| {Path(bag).name} | {a['name']} | "
                        + ' | '.join(text for text, _ in cells) + ' |')
    print('| bag | joint | ln q | ln sigma | d | b |')
    print('|---|---|---|---|---|---|')
    print('\n'.join(rows))
    figure('worst difference', worst, 'standard errors', 'the larger of the two')
    for bag in bags:
        figure(f'tune_stream {Path(bag).name}', after[bag]['seconds'], 's',
               f"before {before[bag]['seconds']:.2f} s")


if __name__ == '__main__':
    main()
