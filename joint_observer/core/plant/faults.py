"""Faults injected into the simulated encoder stream, to test what the observer does with them.

A fault is written ``KIND@T`` or ``KIND@T+ARG`` with T the time (s) since the first sample:

- ``dropout@T+D``: no sample is published for D seconds (a sensor drop-out);
- ``nan@T`` / ``inf@T``: the sample at T reads NaN / +inf on every joint;
- ``duplicate@T``: the sample at T is published twice (a stamp equal to the last);
- ``reorder@T``: the sample at T is held back and published after the next one
  (a stamp older than the last);
- ``jump@T+S``: from T on every stamp is shifted by S seconds (a jump in time; S < 0
  jumps back);
- ``spike@T+A``: the sample at T reads A rad more on every joint (an encoder glitch: an
  outlier for the observer's gate);
- ``step@T+A``: from T on every reading is A rad more on every joint (a real jump in
  position, as after re-homing: the gate must let it through after its run limit).

ARG is in seconds for dropout and jump, in rad for spike and step; those four need one.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from joint_observer.core.errors import ConfigError

Array = NDArray[np.float64]
KINDS = ('dropout', 'nan', 'inf', 'duplicate', 'reorder', 'jump', 'spike', 'step')
#: the kinds that need ARG: seconds for dropout and jump, rad for spike and step
WITH_ARG = ('dropout', 'jump', 'spike', 'step')
_SPEC = re.compile(r'^(?P<kind>[a-z]+)@(?P<at>[0-9.eE+-]+?)(?:\+(?P<arg>-?[0-9.eE+-]+))?$')


@dataclass(frozen=True)
class Fault:
    """One fault: kind, start time (s since the first sample) and argument (s or rad)."""

    kind: str
    at: float
    arg: float = 0.0


def parse_faults(specs: list[str] | tuple[str, ...]) -> tuple[Fault, ...]:
    """Parse ``KIND@T[+ARG]`` strings; refuses a bad one naming the parameter 'faults'."""
    faults = []
    for spec in specs:
        m = _SPEC.match(spec.strip())
        try:
            kind, at = m['kind'], float(m['at'])  # type: ignore[index]
            arg = float(m['arg']) if m['arg'] else 0.0  # type: ignore[index]
        except (TypeError, ValueError):
            kind, at, arg = '', -1.0, 0.0
        needs_arg = kind in WITH_ARG
        bad_arg = (needs_arg and arg == 0) or (kind == 'dropout' and arg < 0)
        if kind not in KINDS or at < 0 or bad_arg:
            msg = (f"parameter 'faults': {spec!r} is not allowed; expected KIND@T or KIND@T+ARG "
                   f'with KIND one of {", ".join(KINDS)}, T >= 0 (s); '
                   'dropout and jump need ARG (s), spike and step ARG (rad)')
            raise ConfigError(msg)
        faults.append(Fault(kind, at, arg))
    return tuple(faults)


class FaultInjector:
    """Turns each sample into the messages to publish, as the faults say."""

    def __init__(self, faults: tuple[Fault, ...]) -> None:
        """Inject ``faults``."""
        self.faults = faults
        self._done: set[int] = set()
        self._held: tuple[int, Array] | None = None

    def _fires(self, i: int, fault: Fault, t: float) -> bool:
        """Whether the once-only fault ``i`` fires at t (s): from its start on, the first time."""
        fires = t >= fault.at and i not in self._done
        if fires:
            self._done.add(i)
        return fires

    def _shifted(self, t: float, stamp: int, position: Array) -> tuple[int, Array]:
        """The stamp (ns) and position (rad) of the sample at t (s) after jumps, steps, spikes."""
        for i, f in enumerate(self.faults):
            if f.kind == 'jump' and t >= f.at:
                stamp += round(f.arg * 1e9)
            elif (f.kind == 'step' and t >= f.at) or (f.kind == 'spike' and self._fires(i, f, t)):
                position = position + f.arg
        return stamp, position

    def apply(self, t: float, stamp: int, position: Array) -> list[tuple[int, Array]]:
        """Return the (stamp ns, position) pairs to publish for the sample at t (s)."""
        out: list[tuple[int, Array]] = [self._shifted(t, stamp, position)]
        for i, f in enumerate(self.faults):
            if f.kind == 'dropout' and f.at <= t < f.at + f.arg:
                out = []
            elif f.kind in ('nan', 'inf', 'duplicate', 'reorder') and self._fires(i, f, t):
                if f.kind == 'duplicate':
                    out = out + out
                elif f.kind == 'reorder':
                    self._held, out = out[0] if out else None, []
                    return out
                else:
                    value = np.nan if f.kind == 'nan' else np.inf
                    out = [(s, np.full_like(p, value)) for s, p in out]
        if self._held is not None and out:
            out, self._held = [*out, self._held], None
        return out
