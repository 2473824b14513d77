#!/usr/bin/env python3
"""Print the table of docs/TUNING.md: model-free velocity RMSE over finite differences'.

Per joint of every bag with truth.

Usage: ``python scripts/truth_table.py [--model M] [--markdown docs/TUNING.md] [BAG ...]``
(default: every bag of bags/ with a ``/joint_states_true`` and no recorded estimates;
``--model white_acceleration``: the table of the model-free default before auto).
``--markdown`` writes the table into that file's section SECTION (replacing the section if it
is there, else appended), headed by the command and the versions it ran with.

Each bag goes through what ``joint-observer replay BAG`` does with no ``--config``: its
noise tuned from its own samples (:func:`joint_observer.offline.tuning.model_free_config`:
white_acceleration and white_jerk, the likeliest kept, the table's ``model``), then
replayed; the figures are ``replay``'s own against the truth
(:func:`joint_observer.offline.figures.evaluate`, 1 s transient left out): velocity RMSE of
the estimate and of finite differences of the encoder over the header stamps, on the same
samples. The bound per joint (test/test_robot_bags.py asserts it): the ratio at most 1.0, and
at most 0.5 where the bag's encoder noise is above its quantization (sigma above
step / sqrt(12), or no quantization at all); which one holds is read from the bag's
``custom_data`` (``noise_above_quantization``, written by scripts/make_robot_bags.py).
"""

from __future__ import annotations

import argparse
import platform
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import yaml

REPO_ROOT = Path(__file__).resolve().parent.parent
BAGS = REPO_ROOT / 'bags'
BOUND_BELOW, BOUND_ABOVE = 1.0, 0.5  # estimate / finite differences, velocity RMSE
SECTION = "## Real robots' bags with no config"


@dataclass(frozen=True)
class JointRow:
    """One joint of one bag: the velocity RMSE of the estimate and of finite differences."""

    bag: str
    joint: str
    estimate: float  # rad/s
    finite_differences: float  # rad/s
    noise_above_quantization: bool
    model: str = ''  # the model the no-config replay ran (the likeliest)

    @property
    def ratio(self) -> float:
        """Estimate over finite differences (inf if finite differences are exact)."""
        return self.estimate / self.finite_differences if self.finite_differences > 0 \
            else float('inf') if self.estimate > 0 else 0.0

    @property
    def bound(self) -> float:
        """The most ``ratio`` may be."""
        return BOUND_ABOVE if self.noise_above_quantization else BOUND_BELOW

    @property
    def passes(self) -> bool:
        """Whether the ratio is within the bound (NaN never is)."""
        return bool(self.ratio <= self.bound)


def custom_data(bag: Path) -> dict[str, str]:
    """The bag's metadata.yaml ``custom_data`` (empty if none)."""
    info = yaml.safe_load((bag / 'metadata.yaml').read_text(encoding='utf-8'))
    return dict(info['rosbag2_bagfile_information'].get('custom_data') or {})


def bags_with_truth(folder: Path = BAGS) -> list[Path]:
    """The bags of ``folder`` that hold ``/joint_states_true`` and no observer's estimates.

    The recorded scenarios (they have ``joint_states_estimated``: their observer has a
    config, see bags/README.md) are left out: the table is of model-free replays.
    """
    from joint_observer.bags import readable_topics

    out = []
    for bag in sorted(p for p in folder.iterdir() if (p / 'metadata.yaml').is_file()):
        topics = {t.lstrip('/') for t in readable_topics(bag)}
        if 'joint_states_true' in topics and 'joint_states_estimated' not in topics:
            out.append(bag)
    return out


def above_quantization(bag: Path, joints: tuple[str, ...]) -> list[bool]:
    """Per joint, whether its encoder noise is above the quantization (bag's custom_data)."""
    text = custom_data(bag).get('noise_above_quantization', '')
    marked = set(filter(None, text.split(',')))
    return [j in marked for j in joints]


def bag_rows(bag: Path, model: str = 'auto') -> list[JointRow]:
    """Tune ``bag`` from its own samples, replay it, and compare with its truth per joint.

    ``model``: the model-free model (``auto``, the default: the likeliest).
    """
    from joint_observer.offline.figures import Series, evaluate, load_run
    from joint_observer.offline.replay import replay
    from joint_observer.offline.streams import joint_stream, read_joint_states
    from joint_observer.offline.tuning import model_free_config

    topic, arrays, report = read_joint_states(bag)
    config, _ = model_free_config(joint_stream(topic, arrays, report), model)
    result = replay(bag, config, topic=topic, read=(arrays, report))
    data = load_run(bag, result.joints, topic=result.topic, by_index=config.joints_by_index)
    estimated = Series(result.stamps, result.position, result.velocity, result.effort)
    ev = evaluate(replace(data, estimated=estimated), sigma=np.sqrt(config.noise.R),
                  Ts=1.0 / config.rate)
    above = above_quantization(bag, result.joints)
    return [JointRow(bag.name, f.name, f.velocity_rmse, f.fd_velocity_rmse, a,
                     config.model.name) for f, a in zip(ev.joints, above, strict=True)]


def markdown(rows: list[JointRow]) -> list[str]:
    """The table as markdown lines."""
    lines = [('| bag | model | joint | noise vs quantization | velocity RMSE estimate (rad/s) | '
              'finite differences (rad/s) | ratio | bound | |'),
             '|---|---|---|---|---|---|---|---|---|']
    lines += [(f'| `{r.bag}` | {r.model} | `{r.joint}` | '
               f'{"above" if r.noise_above_quantization else "below"}'
               f' | {r.estimate:.4g} | {r.finite_differences:.4g} | {r.ratio:.3g} | '
               f'{r.bound:g} | {"ok" if r.passes else "**fails**"} |') for r in rows]
    return lines


def section(rows: list[JointRow]) -> list[str]:
    """The doc's section: heading, the command, versions, the table, the count within bound."""
    import scipy

    failing = sum(not r.passes for r in rows)
    intro = ('Produced by `python scripts/truth_table.py --markdown docs/TUNING.md` '
             f'(python {platform.python_version()}, numpy {np.__version__}, '
             f'scipy {scipy.__version__}). Every bag of bags/ with truth (`/joint_states_true`, '
             "the bags of scripts/make_robot_bags.py: bags/README.md's real-robot bags), "
             'replayed with no config (`joint-observer replay BAG`: tuned from its own '
             'samples for white_acceleration and white_jerk, the model of higher summed '
             'log-likelihood kept, then replayed: white_jerk by the bank of filters, '
             'kalman_bank, white_acceleration by the single filter), against the truth '
             'after a 1 s transient: '
             'velocity RMSE of the estimate and of finite differences over the header stamps, '
             'on the same '
             'samples. Bound (test/test_robot_bags.py): the ratio at most 1.0, at most 0.5 '
             'where the encoder noise is above the quantization (sigma > step / sqrt(12), or '
             'none).')
    return [SECTION, '', intro, '', *markdown(rows), '',
            f'{len(rows) - failing} of {len(rows)} joints within their bound.', '']


def write_section(path: Path, lines: list[str]) -> None:
    """Replace SECTION of ``path`` (up to the next ``## `` heading) by ``lines``, or append."""
    text = path.read_text(encoding='utf-8').splitlines() if path.exists() else []
    if SECTION in text:
        start = text.index(SECTION)
        end = next((i for i in range(start + 1, len(text)) if text[i].startswith('## ')),
                   len(text))
        text[start:end] = lines
    else:
        text += ['', *lines] if text else lines
    path.write_text('\n'.join(text).rstrip('\n') + '\n', encoding='utf-8')
    print(f'wrote {path}')


def main(argv: list[str] | None = None) -> int:
    """Print the table (and write it with --markdown); exit 1 if a joint is over its bound."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('bags', nargs='*', type=Path, metavar='BAG',
                        help='bags (default: every bag of bags/ with truth)')
    parser.add_argument('--model', default='auto',
                        choices=('auto', 'white_acceleration', 'white_jerk'),
                        help="replay's --model (default auto, the no-config default)")
    parser.add_argument('--markdown', type=Path, metavar='FILE',
                        help=f'write the table into FILE\'s section "{SECTION}"')
    args = parser.parse_args(argv)
    if args.markdown and args.model != 'auto':
        parser.error('--markdown writes the no-config table: --model auto (the default) only')
    rows = [row for bag in args.bags or bags_with_truth() for row in bag_rows(bag, args.model)]
    print('\n'.join(markdown(rows)))
    failing = [r for r in rows if not r.passes]
    print(f'\n{len(rows) - len(failing)} of {len(rows)} joints within their bound')
    if args.markdown:
        write_section(args.markdown, section(rows))
    return 1 if failing else 0


if __name__ == '__main__':
    sys.exit(main())
