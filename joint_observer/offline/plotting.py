"""A run as a PNG: position, velocity and torque over time (matplotlib, Agg backend, no ROS).

:func:`plot_run` takes a :class:`joint_observer.offline.figures.RunData` (plain arrays; build
one from a bag with ``figures.load_run``), never a bag path, so the demo and
``joint-observer plot`` draw the same figure.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib as mpl

mpl.use('Agg')
import matplotlib.pyplot as plt
import numpy as np

from joint_observer.core.units import NS_PER_S
from joint_observer.offline.figures import finite_difference

if TYPE_CHECKING:
    from collections.abc import Callable

    from matplotlib.axes import Axes
    from numpy.typing import NDArray

    from joint_observer.offline.figures import Evaluation, RunData

    ToSeconds = Callable[[NDArray[np.int64]], NDArray[np.float64]]

COLOURS = ('tab:blue', 'tab:red', 'tab:green', 'tab:purple', 'tab:brown', 'tab:cyan')


def _velocity_limits(*series: NDArray[np.float64]) -> tuple[float, float] | None:
    """A y-range holding the true and estimated velocity (0.5..99.5 percentiles, padded)."""
    values = np.concatenate([s[np.isfinite(s)] for s in series]) if series else np.zeros(0)
    if not values.size:
        return None
    lo, hi = np.percentile(values, [0.5, 99.5])
    pad = max(0.25 * (hi - lo), 0.05 * max(abs(lo), abs(hi)), 1e-3)
    return float(lo - pad), float(hi + pad)


def plot_run(data: RunData, path: str | Path, *, evaluation: Evaluation | None = None,
             title: str | None = None) -> Path:
    """Write a 3-panel PNG of a run to ``path``; returns the path.

    Panels: position (rad) of the encoder, the truth and the estimate; velocity (rad/s)
    true, estimated and by finite differences (light, y-range clipped to the estimate);
    torque (N m) applied and commanded. With ``evaluation``, the transient left out of
    the figures is shaded and the velocity RMSEs are in the title.
    """
    path = Path(path)
    t0 = data.t0

    def seconds(stamp: NDArray[np.int64]) -> NDArray[np.float64]:
        return (stamp - t0) / NS_PER_S

    fig, (ax_q, ax_v, ax_u) = plt.subplots(3, 1, sharex=True, figsize=(10, 8), dpi=100)
    fd_stamp, fd_velocity = (finite_difference(data.measured) if len(data.measured) > 1
                             else (data.measured.stamp, data.measured.position))
    for j, name in enumerate(data.joints):
        c = COLOURS[j % len(COLOURS)]
        tag = f' {name}' if len(data.joints) > 1 else ''
        ax_q.plot(seconds(data.measured.stamp), data.measured.position[:, j], '.', ms=1.5,
                  color='0.7', label=f'encoder y{tag}')
        ax_q.plot(seconds(data.true.stamp), data.true.position[:, j], color='k', lw=1.0,
                  label=f'true q{tag}')
        ax_q.plot(seconds(data.estimated.stamp), data.estimated.position[:, j], '--', color=c,
                  lw=1.0, label=f'estimate q_hat{tag}')
        ax_v.plot(seconds(fd_stamp), fd_velocity[:, j], '.', ms=1.5, color='#f2b27a',
                  label=f'finite differences{tag} (mostly off this scale)')
        ax_v.plot(seconds(data.true.stamp), data.true.velocity[:, j], color='k', lw=1.0,
                  label=f'true qdot{tag}')
        ax_v.plot(seconds(data.estimated.stamp), data.estimated.velocity[:, j], color=c, lw=1.0,
                  label=f'estimate qdot_hat{tag}')
        _torque(ax_u, data, j, c, tag, seconds)
    limits = _velocity_limits(data.true.velocity, data.estimated.velocity)
    if limits is not None:
        ax_v.set_ylim(*limits)
    if evaluation is not None:
        _shade_transient(fig.axes, data, evaluation, seconds)
    ax_q.set_ylabel('position (rad)')
    ax_v.set_ylabel('velocity (rad/s)')
    ax_u.set_ylabel('torque (N m)')
    ax_u.set_xlabel('time (s)')
    for ax in (ax_q, ax_v, ax_u):
        ax.grid(visible=True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc='upper right', fontsize='small', ncol=3)
    fig.suptitle(title or _title(data, evaluation), fontsize='medium')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format='png')
    plt.close(fig)
    return path


def _torque(ax: Axes, data: RunData, j: int, colour: str, tag: str, seconds: ToSeconds) -> None:
    applied = data.measured.effort[:, j]
    if np.any(np.isfinite(applied)):
        ax.plot(seconds(data.measured.stamp), applied, color='k', lw=0.8,
                label=f'applied (joint_states){tag}')
    if len(data.commands):
        ax.step(seconds(data.commands.stamp), data.commands.effort[:, j], where='post',
                color=colour, lw=0.8, alpha=0.8, label=f'commanded (effort_commands){tag}')


def _shade_transient(axes: list[Axes], data: RunData, ev: Evaluation, seconds: ToSeconds) -> None:
    if not len(data.estimated):
        return
    start = float(seconds(data.estimated.stamp[:1])[0])
    for ax in axes:
        ax.axvspan(start, start + ev.transient, color='0.9', zorder=0, lw=0)


def _title(data: RunData, ev: Evaluation | None) -> str:
    joints = ', '.join(data.joints)
    if ev is None:
        return f'joint_observer run: {joints}'
    figures = '; '.join(f'{j.name}: velocity RMSE estimate {j.velocity_rmse:.4g} rad/s, '
                        f'finite differences {j.fd_velocity_rmse:.4g} rad/s '
                        f'(theory {j.fd_theory:.4g})' for j in ev.joints)
    return f'joint_observer run ({ev.transient:g} s transient shaded)\n{figures}'
