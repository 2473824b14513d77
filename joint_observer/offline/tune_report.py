"""The report of ``joint-observer tune``: a table, a PNG of the innovations, observer params.

Takes the :class:`~joint_observer.core.identification.JointTuning` of each joint (and their
normalized innovations, :func:`~joint_observer.core.identification.innovations`), never a
bag: reading the bag is the CLI's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib as mpl

mpl.use('Agg')
import matplotlib.pyplot as plt
import numpy as np
import scipy.stats

from joint_observer.core.errors import JointObserverError

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from joint_observer.core.identification import JointTuning

#: 2 pi / D within this of an integer: the encoder has that many counts per revolution
COUNTS_TOLERANCE = 1e-6
#: windows of the running NIS in the figure
NIS_WINDOWS = 50


def _num(value: float | None, unit: str = '', fmt: str = '.4g') -> str:
    return '-' if value is None else f'{value:{fmt}}{(" " + unit) if unit else ""}'


def _relative(value: float | None, se_log: float | None) -> str:
    """'1.2e-03 (+-3.1 %)': a value with its standard error of ln as a percentage."""
    if value is None:
        return '-'
    return f'{value:.4g}' + ('' if se_log is None else f' (+-{100 * se_log:.2g} %)')


def _nis_verdict(t: JointTuning) -> str:
    w = t.whiteness
    if w is None:
        return '-'
    inside = w.nis_band[0] <= w.nis_mean <= w.nis_band[1]
    return (f'{w.nis_mean:.3f} {"in" if inside else "OUTSIDE"} [{w.nis_band[0]:.3f}, '
            f'{w.nis_band[1]:.3f}]; windows outside their band: '
            f'{100 * w.nis_windows_outside:.0f} %')


def format_report(tunings: Sequence[JointTuning]) -> str:
    """A block of lines per joint: noise, quantization, q, (d, b), velocity std, whiteness."""
    lines: list[str] = []
    for t in tunings:
        w = t.whiteness
        rows = [
            ('samples', (f'{t.samples} ({t.dropped} left out), {t.rate:.6g} Hz median, '
                        f'{"moves" if t.moves else "still"}')),
            ('encoder noise sigma', _relative(t.sigma, t.se_log_sigma) + ' rad'
             + (' (effective, with quantization)' if t.quantization is not None else '')),
            ('quantization D', '-' if t.quantization is None else
             f'{t.quantization:.6g} rad (2 pi / D = {2 * math.pi / t.quantization:.6g}), '
             f'sigma beyond it {_num(t.sigma_beyond_quantization, "rad")}'),
            ('process noise q', _relative(t.q, t.se_log_q) + ' (rad/s^2)^2 s'),
            ('separable', 'yes' if t.separable else 'no'),
            ('damping d', _num(t.damping, '1/s') + (
                '' if t.se_damping is None else f' +- {t.se_damping:.2g}')),
            ('gain b', _num(t.gain, 'rad/s^2 per N m') + (
                '' if t.se_gain is None else f' +- {t.se_gain:.2g}')),
            ('dynamics', t.dynamics_note),
            ('predicted velocity std', _num(t.predicted_velocity_std, 'rad/s')),
            ('innovation whiteness', '-' if w is None else
             f'{100 * w.outside:.0f} % of lags 1..{len(w.autocorrelation)} outside '
             f'+-{w.band:.3g} (5 % when white)'),
            ('NIS mean', _nis_verdict(t)),
        ]
        if t.note:
            rows.append(('note', t.note))
        lines.append(f'joint {t.name or "?"}')
        lines.extend(f'  {label:<24} {text}' for label, text in rows)
    return '\n'.join(lines)


def observer_params(tunings: Sequence[JointTuning], joints: Sequence[str]) -> dict[str, Any]:
    """The ``observer: {ros__parameters: {...}}`` mapping of a Kalman filter on these joints.

    White-acceleration model, no input. A joint whose step D makes 2 pi / D an integer
    (within 1e-6) gets ``counts_per_revolution = round(2 pi / D)`` and ``encoder_noise =
    sigma_beyond_quantization``: the observer adds D^2 / 12 itself. ``rate`` is the median
    of the joints' median rates (Hz).

    Raises:
        JointObserverError: a joint of ``joints`` has no tuning.

    """
    by_name = {t.name: t for t in tunings}
    missing = [name for name in joints if name not in by_name]
    if missing:
        msg = f'observer_params: no tuning for joint(s) {missing}; tuned: {sorted(by_name)}'
        raise JointObserverError(msg)
    noise, process, counts = [], [], []
    for name in joints:
        t = by_name[name]
        cpr = _counts(t.quantization)
        counts.append(cpr)
        beyond = t.sigma_beyond_quantization if t.sigma_beyond_quantization is not None else 0.0
        noise.append(float(beyond if cpr else t.sigma))
        process.append(float(t.q))
    rates = [by_name[name].rate for name in joints if by_name[name].rate > 0]
    return {'observer': {'ros__parameters': {
        'model': 'white_acceleration',
        'estimator': 'kalman',
        'input_source': 'none',
        'joints': list(joints),
        'rate': float(np.median(rates)) if rates else 1000.0,
        'encoder_noise': noise,
        'process_noise': process,
        'counts_per_revolution': counts,
    }}}


def _counts(D: float | None) -> int:
    """round(2 pi / D) when that is an integer within COUNTS_TOLERANCE, else 0."""
    if D is None or D <= 0:
        return 0
    per_revolution = 2 * math.pi / D
    return round(per_revolution) if abs(per_revolution - round(per_revolution)) <= (
        COUNTS_TOLERANCE) else 0


def plot_report(tunings: Sequence[JointTuning], innovations_by_joint: Mapping[str, ArrayLike],
                path: str | Path) -> Path:
    """Write a PNG: per joint, the innovations' autocorrelation and their running NIS.

    Left: the normalized autocorrelation at lags 1..K with the +-1.96 / sqrt(N) band of a
    white sequence. Right: the mean NIS over NIS_WINDOWS consecutive windows against the
    95 % chi-square band of a window (chi2(n) / n), and the mean of them all at 1.
    """
    path = Path(path)
    rows = max(len(tunings), 1)
    fig, axes = plt.subplots(rows, 2, figsize=(11, 2.8 * rows), dpi=100, squeeze=False)
    for (ax_acf, ax_nis), t in zip(axes, tunings, strict=False):
        nu = np.asarray(innovations_by_joint.get(t.name, []), dtype=np.float64)
        label = t.name or '?'
        if t.whiteness is not None:
            lags = np.arange(1, len(t.whiteness.autocorrelation) + 1)
            ax_acf.bar(lags, t.whiteness.autocorrelation, color='tab:blue', width=0.6)
            for sign in (-1, 1):
                ax_acf.axhline(sign * t.whiteness.band, color='tab:red', ls='--', lw=1)
        ax_acf.set_title(f'{label}: innovation autocorrelation', fontsize='small')
        ax_acf.set_xlabel('lag (samples)')
        if len(nu) >= NIS_WINDOWS:
            windows = np.array_split(nu * nu, NIS_WINDOWS)
            n = min(len(w) for w in windows)
            centres = np.cumsum([len(w) for w in windows]) - 0.5 * len(windows[0])
            ax_nis.plot(centres, [w.mean() for w in windows], '.-', color='tab:blue', lw=1)
            lo, hi = (scipy.stats.chi2.ppf(p, n) / n for p in (0.025, 0.975))
            ax_nis.axhspan(lo, hi, color='tab:green', alpha=0.2, label='95 % band of a window')
            ax_nis.axhline(1.0, color='k', lw=0.8)
            ax_nis.legend(loc='upper right', fontsize='small')
        ax_nis.set_title(f'{label}: running NIS ({NIS_WINDOWS} windows)', fontsize='small')
        ax_nis.set_xlabel('sample')
        for ax in (ax_acf, ax_nis):
            ax.grid(visible=True, alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format='png')
    plt.close(fig)
    return path
