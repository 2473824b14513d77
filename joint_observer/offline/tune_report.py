"""What ``joint-observer tune`` reports: a table per joint, a PNG, and the params file.

The table gives, per joint, the identified encoder noise sigma (and the quantization step D
where the positions sit on a lattice), the process noise q with its standard error, d and b
where the bag has effort, the velocity std the tuned Kalman filter predicts against finite
differences' sqrt(2) sigma / T, and whether the tuned filter's normalized innovations are
white: their autocorrelation at lags 1..K against +-1.96 / sqrt(N), and their mean square
(NIS) against its chi-square band. The PNG draws the same per joint.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib as mpl

mpl.use('Agg')
import matplotlib.pyplot as plt
import numpy as np
import yaml

from joint_observer.core.identification import nis_band
from joint_observer.offline.tuning import q_unit

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import NDArray

    from joint_observer.core.identification import JointTuning

#: at most this fraction of the lags outside the 95 % band counts as white (0.05 expected)
WHITE_OUTSIDE = 0.10


def white(t: JointTuning) -> str:
    """'white', 'not white' or 'no innovations', from the autocorrelation and the NIS."""
    w = t.whiteness
    if w is None:
        return 'no innovations'
    lo, hi = w.nis_band
    ok = w.outside <= WHITE_OUTSIDE and lo <= w.nis_mean <= hi
    return 'white' if ok else 'not white'


def _fd_std(t: JointTuning) -> float:
    """Finite differences' velocity noise std sqrt(2) sigma / T (rad/s), sigma the filter's."""
    return math.sqrt(2.0) * t.sigma_used * t.rate


def _against_fd(t: JointTuning) -> str:
    """The predicted std against finite differences': a ratio only where it can be trusted.

    The prediction holds only if the model fits: with innovations that are not white the
    filter's own P says nothing of its error, and no 'better than' is claimed.
    """
    verdict = white(t)
    if verdict != 'white' or t.predicted_velocity_std is None:
        return (f'no comparison: the innovations are {verdict}, so the filter\'s predicted '
                'std is not its error')
    return f'{_fd_std(t) / t.predicted_velocity_std:.1f}x'


def _joint_lines(t: JointTuning) -> list[str]:
    step = '' if t.quantization is None else (
        f' (quantization D {t.quantization:.3g} rad: sqrt(sigma_0^2 + D^2/12); sigma_0 '
        f'{t.sigma_beyond_quantization:.3g} rad)')
    se_q = '' if t.se_log_q is None else f' (se of ln q {t.se_log_q:.2g})'
    lines = [f'{t.name}: {t.samples} samples at {t.rate:.4g} Hz'
             + (f', {t.dropped} left out (non-finite position or stamp not increasing)'
                if t.dropped else ''),
             f'  sigma {t.sigma:.3g} rad{step}',
             f'  q {t.q:.3g} {q_unit(t.model)}{se_q}']
    if t.used_note:
        lines.append(f'  NOT IDENTIFIED: {t.used_note}; the params file and the filter '
                     f'take sigma {t.sigma_used:.3g} rad, q {t.q_used:.3g} {q_unit(t.model)}')
    if t.damping is not None and t.gain is not None:
        lines.append(f'  d {t.damping:.3g} 1/s (se {t.se_damping:.2g}), b {t.gain:.3g} '
                     f'rad/s^2 per N m (se {t.se_gain:.2g}): {t.dynamics_note}')
    else:
        lines.append(f'  d, b: not identified: {t.dynamics_note}')
    if t.predicted_velocity_std is not None:
        lines.append(f'  predicted velocity std {t.predicted_velocity_std:.3g} rad/s '
                     f'(finite differences {_fd_std(t):.3g} rad/s, {_against_fd(t)})')
    if t.predicted_acceleration_std is not None:
        lines.append(f'  predicted acceleration std {t.predicted_acceleration_std:.3g} rad/s^2')
    w = t.whiteness
    if w is not None:
        lines.append(f'  innovations {white(t)}: {100 * w.outside:.0f} % of lags '
                     f'1..{len(w.autocorrelation)} outside +-{w.band:.3g}, NIS mean '
                     f'{w.nis_mean:.3f} in [{w.nis_band[0]:.3f}, {w.nis_band[1]:.3f}], '
                     f'{100 * w.nis_windows_outside:.0f} % of windows outside their band')
    if t.note:
        lines.append(f'  note: {t.note}')
    return lines


def format_report(topic: str, tunings: Sequence[JointTuning]) -> str:
    """The report of a tuning, one block per joint."""
    model = tunings[0].model if tunings else 'white_acceleration'
    lines = [f'tuned from {topic}: kinematic model ({model}, no input), Kalman filter']
    for t in tunings:
        lines += _joint_lines(t)
    return '\n'.join(lines)


def plot_report(tunings: Sequence[JointTuning], innovations: Sequence[NDArray[np.float64]],
                path: str | Path) -> None:
    """Per joint: the innovations' autocorrelation with its band, and their running NIS."""
    n = max(len(tunings), 1)
    fig, axes = plt.subplots(n, 2, figsize=(11, 2.4 * n + 0.6), squeeze=False)
    for row, (t, nu) in enumerate(zip(tunings, innovations, strict=True)):
        acf, nis = axes[row]
        w = t.whiteness
        if w is None or not len(nu):
            acf.text(0.5, 0.5, f'{t.name}: {t.note or "no innovations"}', ha='center',
                     transform=acf.transAxes)
            nis.axis('off')
            continue
        lags = np.arange(1, len(w.autocorrelation) + 1)
        acf.bar(lags, w.autocorrelation, color='tab:blue', width=0.8)
        acf.axhline(w.band, color='tab:red', ls='--', lw=1)
        acf.axhline(-w.band, color='tab:red', ls='--', lw=1, label='95 % band of white noise')
        acf.set_title(f'{t.name}: innovation autocorrelation ({white(t)})', fontsize=9)
        acf.set_xlabel('lag (samples)', fontsize=8)
        acf.legend(fontsize=7, loc='upper right')
        window = max(1, len(nu) // 50)
        running = np.convolve(nu * nu, np.ones(window) / window, mode='valid')
        nis.plot(running, color='tab:blue', lw=0.8, label=f'NIS, mean of {window} samples')
        nis.axhline(1.0, color='k', lw=0.8)
        lo, hi = nis_band(window)
        nis.axhspan(lo, hi, color='tab:green', alpha=0.2, label='95 % chi-square band')
        nis.set_title(f'{t.name}: sigma {t.sigma_used:.3g} rad, q {t.q_used:.3g}', fontsize=9)
        nis.set_xlabel('sample', fontsize=8)
        nis.legend(fontsize=7, loc='upper right')
    fig.tight_layout()
    fig.savefig(Path(path), dpi=90)
    plt.close(fig)


def params_yaml(parameters: dict[str, Any], *, source: str) -> str:
    """A ROS 2 params file with the observer's section, which the node takes as it is."""
    header = (f'# observer parameters tuned by `joint-observer tune` from {source}\n'
              '#   observer --ros-args --params-file THIS_FILE\n')
    body = yaml.safe_dump({'/**/observer': {'ros__parameters': parameters}}, sort_keys=False,
                          default_flow_style=None)
    return header + body
