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

from joint_observer.core.identification.noise import nis_band
from joint_observer.offline.tuning import q_unit

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import NDArray

    from joint_observer.core.identification.noise import JointTuning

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
        return (f"no comparison: the innovations are {verdict}, so the filter's predicted "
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
    height = 2.4 * n + 0.6  # inches
    fig, axes = plt.subplots(n, 2, figsize=(11, height), squeeze=False)
    # margins in inches, not fig.tight_layout(): that draws the whole figure once more to
    # measure its text (0.7 s of an hour's tune, 7 joints), and these labels are known
    fig.subplots_adjust(left=0.075, right=0.99, wspace=0.2, top=1.0 - 0.35 / height,
                        bottom=0.5 / height, hspace=0.85 / (2.4 - 0.85))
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
        # the running mean by differences of the running sum (a convolution with a window
        # of N / 50 costs N^2 / 50: minutes for an hour at 1 kHz), drawn at some 5000
        # points (it is smooth over a window of N / 50: nothing is lost to the eye)
        energy = np.concatenate([[0.0], np.cumsum(nu * nu)])
        running = (energy[window:] - energy[:-window]) / window
        every = max(1, len(running) // 5000)
        nis.plot(np.arange(0, len(running), every), running[::every], color='tab:blue',
                 lw=0.8, label=f'NIS, mean of {window} samples')
        nis.axhline(1.0, color='k', lw=0.8)
        lo, hi = nis_band(window)
        nis.axhspan(lo, hi, color='tab:green', alpha=0.2, label='95 % chi-square band')
        nis.set_title(f'{t.name}: sigma {t.sigma_used:.3g} rad, q {t.q_used:.3g}', fontsize=9)
        nis.set_xlabel('sample', fontsize=8)
        nis.legend(fontsize=7, loc='upper right')
    fig.savefig(Path(path), dpi=90)
    plt.close(fig)


#: the tuned observer parameters the velocity filler takes as they are
FILLER_SHARED = ('rate', 'timeout', 'max_position')
#: the tuned per-joint ones (one value per joint in the observer's section)
FILLER_PER_JOINT = ('encoder_noise', 'counts_per_revolution', 'process_noise')


def filler_parameters(parameters: dict[str, Any], white_acceleration: dict[str, Any] | None = None
                      ) -> tuple[dict[str, Any], list[str]]:
    """The velocity filler's section for the observer ``parameters`` tune wrote; notes on it.

    The joints by name with their values, and ``*`` (the filler's defaults) for any joint
    the bag did not have; a stream without names (estimated by index) takes one value
    for every joint: the median sigma and q, the counts where all joints agree (else 0).
    The filler's model is white acceleration: a q tuned for another model (white_jerk, in
    other units): the per-joint noise of ``white_acceleration`` (the observer parameters
    identified for white acceleration on the same stream) is taken if given, else the
    observer's sigma and the filler's default q.
    """
    from joint_observer.core.config import ANY_JOINT, VELOCITY_FILLER, registry
    from joint_observer.core.schema import by_name

    by_index = parameters['joints_by_index']
    out: dict[str, Any] = {'joints': [ANY_JOINT] if by_index
                           else [*parameters['joints'], ANY_JOINT]}
    out.update({name: parameters[name] for name in FILLER_SHARED})
    notes = [('velocity_filler: the stream names no joint: one value for every joint (the '
              'median sigma and q of its joints)') if by_index else
             (f"velocity_filler: {ANY_JOINT!r} is every joint not in the bag, with the "
              "filler's defaults")]
    per_joint = list(FILLER_PER_JOINT)
    values_of = parameters
    if parameters['model'] != registry.OBSERVER_MODEL.name and white_acceleration:
        values_of = white_acceleration
        notes.append(f"velocity_filler: the noise identified for the filler's model, "
                     f'{registry.OBSERVER_MODEL.name} (the observer runs '
                     f"{parameters['model']})")
    elif parameters['model'] != registry.OBSERVER_MODEL.name:
        per_joint.remove('process_noise')
        notes.append(f"velocity_filler: process_noise is the filler's default: q was tuned "
                     f"for {parameters['model']}, the filler's model is "
                     f'{registry.OBSERVER_MODEL.name}')
    for name in per_joint:
        values = values_of[name]
        if not by_index:
            out[name] = [*values, *by_name(VELOCITY_FILLER, name).default]
        elif name == 'counts_per_revolution':
            out[name] = [values[0] if len(set(values)) == 1 else 0]
        else:
            out[name] = [float(np.median(values))]
    return out, notes


def params_yaml(parameters: dict[str, Any], *, source: str, topic: str,
                white_acceleration: dict[str, Any] | None = None) -> str:
    """A ROS 2 params file of an observer and a velocity filler, which both take as it is.

    A section each (``/**/observer``, ``/**/velocity_filler``), not shared ``/**`` keys: the
    two nodes' parameters differ (the filler has no model, estimator, input_source or
    joints_by_index; its ``joints`` are those its per-joint values are for, with ``*``
    for the others), and a ``/**`` section would reach every node given the file (a
    controller, a sim_joint), each refusing the keys it does not know.
    """
    filler, notes = filler_parameters(parameters, white_acceleration)
    remap = '' if topic in ('/joint_states', 'joint_states') else f' -r joint_states:={topic}'
    header = [f'# tuned by `joint-observer tune` on topic {topic} of the bag {source}',
              f"#   model {parameters['model']}, rate {parameters['rate']:.6g} Hz",
              '# one file for the observer and the velocity filler, a section each:',
              f'#   observer --ros-args --params-file THIS_FILE{remap}',
              f'#   velocity_filler --ros-args --params-file THIS_FILE{remap}',
              *(f'# {note}' for note in notes)]
    body = yaml.safe_dump({'/**/observer': {'ros__parameters': parameters},
                           '/**/velocity_filler': {'ros__parameters': filler}},
                          sort_keys=False, default_flow_style=None)
    return '\n'.join(header) + '\n' + body
