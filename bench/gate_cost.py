"""Outlier gate: cost per message of the pipeline with the gate on against off.

In process, ObserverPipeline.process on plain message objects (1 joint and 7 joints, 1 kHz
on the grid, a noisy sine read with the observer's encoder noise, so the gate judges real
innovations and rejects nothing but the odd chi-square tail), the first messages left out
as the warm-up (through the gate, the steady-state Kalman filter propagates P from P0 until
it settles, about 1 s; the Luenberger observer its error covariance, about 5 s with the
lesson's slow poles, and the quick mode's warm-up is shorter); best of a few runs, each
variant with ``outlier_threshold`` 0 and 5 in the same process, the ratio on against off.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from _common import VARIANTS, figure, header, joint_states, parser, pipeline_cost

from joint_observer.core.config import parse_observer
from joint_observer.core.stream.pipeline import ObserverPipeline

PERIOD_NS = 1_000_000
SIGMA = 0.01  # rad, the encoder noise of the stream and of the observer
THRESHOLD = 5.0


def messages(count: int, joints: list[str], seed: int = 0) -> list[Any]:
    """``count`` JointState-like messages of ``joints``, 1 ms apart, noisy sines."""
    rng = np.random.default_rng(seed)
    t = np.arange(count) * 1e-3
    positions = np.sin(t)[:, None] + SIGMA * rng.standard_normal((count, len(joints)))
    stamps = 1_000 * 1_000_000_000 + np.arange(1, count + 1) * PERIOD_NS
    return joint_states(stamps, joints, positions)


def cost(params: dict[str, Any], msgs: list[Any], warmup: int, repeats: int) -> tuple[float, int]:
    """Best seconds per message of the pipeline over msgs[warmup:]; outliers counted."""
    joints = list(msgs[0].name)
    best, pipeline = pipeline_cost(lambda: ObserverPipeline(parse_observer({
        'joints': joints, 'encoder_noise': [SIGMA], 'input_source': 'none', **params})),
        msgs, warmup, repeats)
    return best, pipeline.drops['outlier']


def main() -> None:
    """Pipeline cost per message, gate on against off."""
    p = parser(__doc__.splitlines()[0])
    args = p.parse_args()
    count, warmup, repeats = (3000, 1500, 2) if args.quick else (25000, 10000, 3)
    header('outlier gate: pipeline cost per message, gate on against off')
    print(f'{count - warmup} messages per run after {warmup} of warm-up, best of {repeats}; '
          f'gate on: outlier_threshold {THRESHOLD:g}')
    for n in (1, 7):
        joints = [f'joint{i + 1}' for i in range(n)]
        msgs = messages(count, joints)
        for name, params in VARIANTS.items():
            off, _ = cost({**params, 'outlier_threshold': 0.0}, msgs, warmup, repeats)
            on, outliers = cost({**params, 'outlier_threshold': THRESHOLD}, msgs, warmup,
                                repeats)
            figure(f'{name}, {n} joint(s), gate off', off * 1e6, 'us/message')
            figure(f'{name}, {n} joint(s), gate on', on * 1e6, 'us/message',
                   f'{on / off:.2f}x off; {outliers} outliers in {count} messages')


if __name__ == '__main__':
    main()
