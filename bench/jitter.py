"""Jittered stamps: cost per message of the pipeline on a real driver's stamps against a grid.

A robot's ``joint_states`` are stamped by its driver: dt jitters by tens of microseconds
around the period, so nearly every dt is new to the nanosecond. The estimators discretize
at dt rounded to whole microseconds (``core.estimators.dt_key``), so the jitter makes a
bounded set of cached discretizations instead of an expm per message.

In process, ObserverPipeline.process on plain message objects (1 joint, 1 kHz, seeded
uniform jitter of +-J us, J = 0 is the grid), the first messages left out as the warm-up
that fills the dt cache; the figure is the best of a few runs, and each ratio is to the
grid of the same estimator in the same process. The baseline of the rounding itself is the
same pipeline with the estimator's dt left exact (its ``_dt_key`` replaced by the identity:
what every estimator did before the rounding), in the same process.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from _common import VARIANTS, figure, header, joint_states, parser, pipeline_cost

from joint_observer.core.config import parse_observer
from joint_observer.core.stream.pipeline import ObserverPipeline

PERIOD_NS = 1_000_000
JITTERS_US = (0, 20, 100)


def messages(count: int, jitter_us: int, seed: int = 0) -> list[Any]:
    """``count`` JointState-like messages of one joint, stamps 1 ms +- jitter apart."""
    rng = np.random.default_rng(seed)
    jitter = jitter_us * 1000
    steps = np.full(count, PERIOD_NS, dtype=np.int64)
    if jitter:
        steps += rng.integers(-jitter, jitter + 1, size=count)
    stamps = 1_000 * 1_000_000_000 + np.cumsum(steps)
    return joint_states(stamps, ['joint1'], ([0.01 * np.sin(1e-3 * k)] for k in range(count)))


def cost(params: dict[str, Any], msgs: list[Any], warmup: int, repeats: int, *,
         exact: bool = False) -> float:
    """Best seconds per message of the pipeline over msgs[warmup:], after the warm-up."""
    def make() -> ObserverPipeline:
        pipeline = ObserverPipeline(parse_observer({'joints': ['joint1'], **params}))
        if exact:  # every dt to the nanosecond: a discretization per new dt
            pipeline.estimator._dt_key = lambda dt_ns: dt_ns  # type: ignore[method-assign] # noqa: SLF001
        return pipeline

    best, pipeline = pipeline_cost(make, msgs, warmup, repeats)
    if pipeline.used != len(msgs):
        msg = f'{params}: {len(msgs) - pipeline.used} messages dropped: {pipeline.drops}'
        raise RuntimeError(msg)
    return best


def main() -> None:
    """Pipeline cost per message with jittered stamps against the grid."""
    p = parser(__doc__.splitlines()[0])
    args = p.parse_args()
    count, warmup, repeats = (3000, 1000, 2) if args.quick else (20000, 5000, 3)
    header('jittered stamps: pipeline cost per message')
    print(f'{count - warmup} messages per run after {warmup} of warm-up, best of {repeats}')
    for name, params in VARIANTS.items():
        grid = None
        for jitter in JITTERS_US:
            c = cost(params, messages(count, jitter), warmup, repeats)
            grid = c if grid is None else grid
            figure(f'{name}, jitter +-{jitter} us', c * 1e6, 'us/message',
                   f'{c / grid:.2f}x the grid')
            if jitter:
                e = cost(params, messages(count, jitter), warmup, repeats, exact=True)
                figure(f'{name}, jitter +-{jitter} us, exact dt', e * 1e6, 'us/message',
                       f'rounded dt: {e / c:.2f}x faster')


if __name__ == '__main__':
    main()
