"""Noise identification of an encoder-read joint from its own recording.

A kinematic model of one joint: the chain of n integrators driven by white noise on its
last state (white acceleration, n = 2, by default; white jerk, n = 3), sampled at the
recorded stamps ``t[k]`` (dt[k] = t[k+1] - t[k], s, jittered)::

    x = [q, q', ...]           x[k+1] = Ad x[k] + w[k],   y[k] = q[k] + v[k]
    Ad = expm(A dt)            Qd = Van Loan of diag(0, ..., 0, q),   R = sigma^2
    n = 2: Ad = [[1, dt], [0, 1]],  Qd = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]

with q the noise intensity on the last state ((rad/s^2)^2 s for the acceleration,
(rad/s^3)^2 s for the jerk) and sigma the encoder noise (rad). Both are found by
maximizing the exact innovations likelihood of the Kalman filter of that model over the
actual dts. sigma^2 is concentrated out: with ``R = 1`` and ``Q`` scaled by
``r = q / sigma^2`` the filter's innovations e[k] and variances s[k] give
``sigma^2 = mean(e^2 / s)``, and ``-2 log L = N log(sigma^2) + sum(log s) + const`` is
searched over log r alone, from the moment (ALS) estimate on (n = 2; a larger chain
starts at rho = 1 and lets the search widen).

Where effort u (N m) is recorded, damping d (1/s) and gain b (rad/s^2 per N m) of
``q'' = -d q' + b u + w`` are fitted by least squares on windowed integrals of positions
(:func:`joint_observer.core.identification.dynamics.identify_dynamics`). Every figure is
finite: what cannot be identified is None, with the reason.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.optimize
import scipy.special
from numpy.typing import ArrayLike, NDArray

from joint_observer.core.compiled import njit
from joint_observer.core.errors import JointObserverError
from joint_observer.core.estimators.kalman_step import (
    correct_state,
    predict_covariance,
    predict_state,
    update,
)
from joint_observer.core.identification.dynamics import Dynamics, identify_dynamics
from joint_observer.core.linear.design import steady_state_kalman
from joint_observer.core.models.base import JointModel, quantization_variance
from joint_observer.core.models.white_acceleration import WhiteAcceleration
from joint_observer.core.state import ACCELERATION, VELOCITY
from joint_observer.core.units import NS_PER_S

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

Array = NDArray[np.float64]

#: fewer samples than this are not identified
MIN_SAMPLES = 20
#: a joint with fewer distinct positions than this is still (counted over the first
#: DISTINCT_PROBE samples, and over all where those have fewer)
MIN_DISTINCT = 5
DISTINCT_PROBE = 4096
#: identify_joint_models' ``quantization`` when the caller has not found it
FIND = 'find'
#: a joint moves when its positions span more than this many sigma
MOVE_SPAN_SIGMAS = 20.0
#: separable: the standard error of log sigma is at most ln(1.2) / 3 (sigma within 20 %
#: at three standard errors) and that of log q at most ln(1.5) / 3 (q within a factor 1.5)
MAX_SE_LOG_SIGMA = math.log(1.2) / 3.0
MAX_SE_LOG_Q = math.log(1.5) / 3.0
#: the search range of rho = q T^(2n-1) / sigma^2 (T the median dt, n the chain's states):
#: process over encoder noise
RHO_BOUNDS = (1e-14, 1e14)
#: RHO_BOUNDS in ln r, the variable the likelihood is searched over
LOG_RHO_BOUNDS = (math.log(RHO_BOUNDS[0]), math.log(RHO_BOUNDS[1]))
#: a rise of -ln L below this is a plateau to the search (0.02 in deviance)
FLAT = 0.01
#: a q the data do not identify is raised to at least the q whose filter's bandwidth is
#: 1 / FOLLOW_SAMPLES rad per sample: rho = q T^(2n-1) / sigma^2 >= FOLLOW_SAMPLES^(-2n)
#: (see :func:`_used_noise`; what it follows and at what noise: docs/BENCHMARKS.md,
#: "Measurements behind the code's choices")
FOLLOW_SAMPLES = 5.0
#: the lags of the innovation autocorrelation reported
WHITENESS_LAGS = 20
#: the NIS is checked over this many consecutive windows
NIS_WINDOWS = 10
#: 95 % two-sided normal quantile
Z95 = 1.959963984540054
#: the lattice test: > 99 % of the positions within 1e-6 D of offset + n D
LATTICE_FRACTION = 0.99
LATTICE_TOLERANCE = 1e-6


#: the name of the noise on the last state of a chain of n states
_NOISE_NAMES = {2: 'acceleration noise', 3: 'jerk noise'}


class IdentificationError(JointObserverError):
    """The arrays handed to the identification do not fit together (shape, dtype)."""


@dataclass(frozen=True)
class Whiteness:
    """How white the tuned filter's normalized innovations nu = e / sqrt(sigma^2 s) are.

    Attributes:
        autocorrelation: sum(nu[k] nu[k+j]) / sum(nu^2) for lags j = 1..K.
        band: 1.96 / sqrt(N): 95 % of the lags of a white sequence fall within +-band.
        outside: fraction of the K lags outside +-band (about 0.05 when white).
        nis_mean: mean(nu^2); 1 at the likelihood's optimum by construction.
        nis_band: the 95 % band of mean(nu^2) for N samples, chi2(N) / N.
        nis_windows_outside: fraction of NIS_WINDOWS consecutive windows whose mean NIS
            falls outside their own chi-square band (noise that changes over the run).

    """

    autocorrelation: tuple[float, ...]
    band: float
    outside: float
    nis_mean: float
    nis_band: tuple[float, float]
    nis_windows_outside: float


@dataclass(frozen=True)
class JointTuning:
    """The identified noise (and, with effort, dynamics) of one joint.

    Attributes:
        name: the joint.
        samples: finite, strictly increasing samples used.
        dropped: samples left out (non-finite position, stamp not after the previous one).
        rate: median sample rate (Hz), 0 with fewer than 2 samples.
        moves: the positions take MIN_DISTINCT values or more and span > 20 sigma.
        sigma: encoder noise (rad); for a quantized encoder the effective
            sqrt(sigma_0^2 + D^2 / 12).
        quantization: the encoder's step D (rad), None when the positions are on no lattice.
        sigma_beyond_quantization: sqrt(max(sigma^2 - D^2 / 12, 0)) (rad), None unquantized.
        q: white-acceleration intensity ((rad/s^2)^2 s).
        se_log_q, se_log_sigma: standard errors of ln q and ln sigma from the observed
            information (the likelihood's Hessian); None where it is singular.
        separable: the data pins sigma within 20 % and q within a factor 1.5 at 3 standard
            errors (see MAX_SE_LOG_SIGMA); when False, ``note`` says which bound holds.
        note: one line on what was found or why not ('' when all is well).
        damping, gain: d (1/s) and b (rad/s^2 per N m), None with ``dynamics_note``.
        se_damping, se_gain: their standard errors, same units.
        dynamics_r2: R^2 of the windowed fit, None where none was made.
        dynamics_note: why d and b are None, or the window of the fit.
        predicted_velocity_std: sqrt(P[1, 1]) of the steady-state Kalman filter at the
            median dt with these q and sigma (rad/s), None where they are not identified.
        whiteness: the tuned filter's innovations, None without innovations.
        model: the name of the identified model (its q is the noise on its last state).
        predicted_acceleration_std: sqrt(P[2, 2]) (rad/s^2) as predicted_velocity_std, for
            a model with an acceleration state; None otherwise.
        q_used, sigma_used: what a filter and a params file take: q and sigma where the
            data identify them; where they cannot be told from 0, the values of
            :func:`_used_noise` (``used_note`` says which and why). predicted_*_std and
            whiteness are those of the filter with q_used and sigma_used.
        used_note: the parameters not identified and what was used instead ('' when none).
        log_likelihood: ln p(y[given:] | y[:given]) (nats) at q and sigma, as
            :func:`log_likelihood` gives it, when :func:`identify_joint` was asked for it
            (``given``) and the joint is identified; None otherwise.

    """

    name: str
    samples: int
    dropped: int
    rate: float
    moves: bool
    sigma: float
    quantization: float | None
    sigma_beyond_quantization: float | None
    q: float
    se_log_q: float | None
    se_log_sigma: float | None
    separable: bool
    note: str
    damping: float | None
    gain: float | None
    se_damping: float | None
    se_gain: float | None
    dynamics_r2: float | None
    dynamics_note: str
    predicted_velocity_std: float | None
    whiteness: Whiteness | None
    model: str = WhiteAcceleration.name
    predicted_acceleration_std: float | None = None
    q_used: float = 0.0
    sigma_used: float = 0.0
    used_note: str = ''
    log_likelihood: float | None = None


# -- the filter -----------------------------------------------------------------------------
#: the covariance's cycles (in the last bits, at a constant dt) the scan recognizes: those
#: whose length divides this (1, 2, 3, 4, 6, 12)
CYCLE = 12


@njit
def _chain_filter(dt: Array, y: Array, x0: Array, P0: Array, q: float, R: float,  # noqa: C901, PLR0912, PLR0915, PLR0917 - one loop, compiled whole
                  e: Array, s: Array, X: Array, Pd: Array, cycle: int = CYCLE
                  ) -> tuple[float, float]:
    """:func:`chain_scan`'s filter; writes e and s, X and Pd where they have rows (or none).

    Returns (sum ln s, sum e^2 / s), each summed with Kahan's compensation (3.6 M terms
    must not drift by more than the rise the likelihood's search resolves).

    The step is :mod:`~joint_observer.core.estimators.kalman_step`'s. The covariance does
    not depend on the readings: at a constant dt it settles, in floats, on a fixed point or
    a short cycle (the last bits alternate). Where step k leaves P exactly (bit for bit) as
    step k - m left it (m = ``cycle``: a cycle of any length that divides it), and the
    last m steps had one dt, every later step at that dt repeats the P-, S and G of the
    step m before; they are kept (step k's in slot k mod m) and only the state is stepped,
    the same floats without the covariance's arithmetic, until the dt changes.
    """
    T = y.shape[0]
    n = x0.shape[0]
    store, states = e.shape[0] > 0, X.shape[0] > 0
    fact = np.ones(2 * n)
    for i in range(1, 2 * n):
        fact[i] = fact[i - 1] * i
    coef = np.empty((n, n))  # Qd[i, j] = q h^(a+b+1) coef[i, j]
    for i in range(n):
        for j in range(n):
            a, b = n - 1 - i, n - 1 - j
            coef[i, j] = 1.0 / (fact[a] * fact[b] * (a + b + 1))
    Ad = np.zeros((n, n))  # Ad[i, j] = h^(j-i) / (j-i)!
    Qd = np.empty((n, n))  # per unit q
    Bd = np.zeros(n)  # no input
    hp = np.ones(2 * n)  # h^0 .. h^(2n-1)
    x, xp = x0.copy(), np.empty(n)
    # step k's filtered P, gain and S in slot k mod m (P0 is step -1's)
    m_ = cycle
    Ph, G, Ss = np.full((m_, n, n), np.nan), np.zeros((m_, n)), np.zeros(m_)
    Ph[m_ - 1] = P0
    Pp = np.empty((n, n))
    AP, IGC, W = np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
    h_last, run, frozen = np.nan, 0, False
    S_logged, log_S = np.nan, 0.0
    L, L_c, M, M_c = 0.0, 0.0, 0.0, 0.0
    now = m_ - 1  # k mod m, stepped (no division in the loop); before: (k - 1) mod m
    for k in range(T):
        h = dt[k]
        before = now
        now = 0 if now == m_ - 1 else now + 1
        if h == h_last:
            run += 1
        else:
            run, frozen = 1, False
            for i in range(1, 2 * n):
                hp[i] = hp[i - 1] * h
            for i in range(n):
                for j in range(i, n):
                    Ad[i, j] = hp[j - i] / fact[j - i]
                for j in range(n):
                    Qd[i, j] = hp[2 * n - 1 - i - j] * coef[i, j]
        predict_state(Ad, Bd, x, 0.0, xp)
        innovation = y[k] - xp[0]
        if frozen:  # this step repeats the P, S and G of the step m before
            correct_state(xp, G[now], innovation)
        else:
            predict_covariance(Ad, Qd, q, Ph[before], AP, Pp)
            Ss[now] = Pp[0, 0] + R
            update(Pp, xp, innovation, Ss[now], R, True, G[now], IGC, W)
            repeats = run >= m_
            for i in range(n):
                for j in range(n):
                    repeats = repeats and Pp[i, j] == Ph[now, i, j]
                    Ph[now, i, j] = Pp[i, j]
            frozen = repeats
        x, xp = xp, x
        h_last = h
        S = Ss[now]
        if S_logged != S:
            S_logged, log_S = S, math.log(S)
        term = log_S - L_c  # Kahan: L += ln S, M += e^2 / S
        total = L + term
        L_c = (total - L) - term
        L = total
        term = innovation * innovation / S - M_c
        total = M + term
        M_c = (total - M) - term
        M = total
        if store:
            e[k] = innovation
            s[k] = S
        if states:
            for i in range(n):
                X[k, i] = x[i]
                Pd[k, i] = Ph[now, i, i]
    return L, M


def chain_scan(dt: Array, y: Array, x0: Array, P0: Array, q: float, R: float
               ) -> tuple[Array, Array, Array, Array]:
    """Run the Kalman filter of the n-integrator chain over y[0..T-1] from the state before it.

    ``x0`` (n,) = [q, q', ...] (rad, rad/s, ...) and ``P0`` (n, n) are the filtered state
    and covariance at the sample before y[0]; ``dt[k]`` (s) is the step that ends at y[k].
    Over a step h the chain has ``Ad[i, j] = h^(j-i) / (j-i)!`` and, for white noise of
    intensity q on its last state, ``Qd[i, j] = q h^(a+b+1) / (a! b! (a+b+1))`` with
    ``a = n-1-i``, ``b = n-1-j`` (the Van Loan integral in closed form). ``q`` and ``R``
    (rad^2) may be scaled together: the innovations do not change and the variances scale
    with them. The step is the Kalman filter's (Joseph form, C = [1, 0, ...])::

        x- = Ad x,   P- = Ad P Ad' + Qd,   S = P-[0, 0] + R,   G = P-[:, 0] / S
        x = x- + G e,   P = (I - G C) P- (I - G C)' + G R G'

    Returns:
        e (T,): innovations y - C x- (rad); s (T,): their variances C P- C' + R (rad^2);
        X (T, n): filtered states; Pd (T, n): the diagonal of their covariance.

    """
    T, n = y.shape[0], x0.shape[0]
    e, s, X, Pd = np.empty(T), np.empty(T), np.empty((T, n)), np.empty((T, n))
    _chain_filter(np.asarray(dt, dtype=np.float64), np.asarray(y, dtype=np.float64),
                  np.asarray(x0, dtype=np.float64), np.asarray(P0, dtype=np.float64),
                  float(q), float(R), e, s, X, Pd)
    return e, s, X, Pd


def chain_sums(dt: Array, y: Array, x0: Array, P0: Array, q: float, R: float
               ) -> tuple[float, float]:
    """(sum ln s, sum e^2 / s) of :func:`chain_scan`'s filter, in one pass, nothing stored."""
    n = x0.shape[0]
    none, rows = np.empty(0), np.empty((0, n))
    return _chain_filter(np.asarray(dt, dtype=np.float64), np.asarray(y, dtype=np.float64),
                         np.asarray(x0, dtype=np.float64), np.asarray(P0, dtype=np.float64),
                         float(q), float(R), none, none, rows, rows)


def kinematic_scan(dt: Array, y: Array, x0: Array, P0: Array, q: float, R: float
                   ) -> tuple[Array, Array, Array, Array]:
    """:func:`chain_scan` of the white-acceleration model, its P given and read packed.

    ``x0 = [q, q']`` (rad, rad/s) and ``P0 = [P00, P01, P11]`` are the filtered state and
    covariance at the sample before y[0]; ``q`` in (rad/s^2)^2 s, ``R`` in rad^2.

    Returns:
        e (n,): innovations (rad); s (n,): their variances (rad^2); v (n,): filtered
        velocities (rad/s); pvv (n,): their variances P[1, 1] ((rad/s)^2).

    """
    P = np.array([[P0[0], P0[1]], [P0[1], P0[2]]], dtype=np.float64)
    e, s, X, Pd = chain_scan(dt, y, np.asarray(x0, dtype=np.float64), P, q, R)
    return e, s, X[:, VELOCITY].copy(), Pd[:, VELOCITY].copy()


def _chain(n: int, h: float) -> Array:
    """Ad of the n-integrator chain over h (s), h < 0 going back."""
    return np.array([[h ** (j - i) / math.factorial(j - i) if j >= i else 0.0
                      for j in range(n)] for i in range(n)])


def _chain_noise(n: int, h: float, q: float) -> Array:
    """Qd of the n-integrator chain over h (s), white noise of intensity q on its last state.

    Van Loan's integral in closed form: ``Qd[i, j] = q h^(a+b+1) / (a! b! (a+b+1))``,
    ``a = n-1-i``, ``b = n-1-j`` (as :func:`chain_scan` steps it).
    """
    return np.array([[q * h ** (2 * n - 1 - i - j) / (math.factorial(n - 1 - i)
                      * math.factorial(n - 1 - j) * (2 * n - 1 - i - j)) for j in range(n)]
                     for i in range(n)])


def diffuse_start(dt: Array, y: Array, q: float, R: float, n: int = 2) -> tuple[Array, Array]:
    """The state at y[n-1] and its covariance given only y[0..n-1] (no prior on the state).

    The chain's state at ``t[n-1]`` maps to each earlier reading by going back:
    ``y[k] = C Ad(t[k] - t[n-1]) x - eta_k``, eta the process noise between and the encoder
    noise. The n readings fix x exactly: ``x = H^-1 y`` with H's rows ``C Ad(t[k] - t[n-1])``,
    its error ``H^-1 eta`` of covariance ``H^-1 cov(eta) H^-T``. For n = 2:
    ``x = [y1, (y1 - y0) / dt0]``, ``P00 = R``, ``P01 = R / dt0``,
    ``P11 = (2 R + q dt0^3 / 3) / dt0^2``. The innovations after it then give the exact
    likelihood of y[n:] given y[:n]. P is ``R P_R + q P_q`` (:func:`diffuse_parts`).
    """
    x, P_R, P_q = diffuse_parts(dt, y, n)
    return x, R * P_R + q * P_q


def diffuse_parts(dt: Array, y: Array, n: int = 2) -> tuple[Array, Array, Array]:
    """:func:`diffuse_start`'s state x and its covariance in two parts: P = R P_R + q P_q.

    cov(eta) is R I plus the process noise's, whose Qd over each step is q times that of
    q = 1 (white noise on the last state: Van Loan's integral is linear in q), so
    ``P_R = H^-1 H^-T`` and ``P_q = H^-1 cov(eta | q = 1, R = 0) H^-T`` serve every q and R
    of a search: found once per stream (or block), not once per pass.
    """
    t = np.concatenate([[0.0], np.cumsum(dt[:n - 1])])
    t = t - t[-1]  # time from the reference sample, <= 0
    H = np.stack([_chain(n, float(tk))[0] for tk in t])
    # eta_k = C Ad(t_k - t_(j+1)) w_j summed over the steps j >= k, plus v_k
    cov_q = np.zeros((n, n))
    for j in range(n - 1):
        Qd = _chain_noise(n, float(t[j + 1] - t[j]), 1.0)
        a = np.stack([_chain(n, float(t[k] - t[j + 1]))[0] if k <= j else np.zeros(n)
                      for k in range(n)])
        cov_q += a @ Qd @ a.T
    Hinv = np.linalg.inv(H)
    P_R, P_q = Hinv @ Hinv.T, Hinv @ cov_q @ Hinv.T
    return Hinv @ y[:n], 0.5 * (P_R + P_R.T), 0.5 * (P_q + P_q.T)


def filter_pass(dt: Array, y: Array, q: float, R: float, n: int = 2
                ) -> tuple[Array, Array, Array, Array]:
    """:func:`chain_scan` over y[n:] from the :func:`diffuse_start` at y[:n].

    Returns e, s, the filtered velocities v (rad/s) and their variances pvv, as
    :func:`kinematic_scan`, one per sample from y[n] on.
    """
    x, P = diffuse_start(dt, y, q, R, n)
    e, s, X, Pd = chain_scan(dt[n - 1:], y[n:], x, P, q, R)
    return e, s, X[:, VELOCITY].copy(), Pd[:, VELOCITY].copy()


def filter_innovations(dt: Array, y: Array, q: float, R: float, n: int = 2
                       ) -> tuple[Array, Array]:
    """:func:`filter_pass`'s innovations e (rad) and their variances s (rad^2) alone.

    The same floats, without the filtered states and their variances (one pass, two
    arrays stored).
    """
    x, P = diffuse_start(dt, y, q, R, n)
    T = len(y) - n
    e, s = np.empty(T), np.empty(T)
    rows = np.empty((0, n))
    _chain_filter(np.ascontiguousarray(dt[n - 1:], dtype=np.float64),
                  np.ascontiguousarray(y[n:], dtype=np.float64), x, P, float(q), float(R),
                  e, s, rows, rows)
    return e, s


def filter_sums(dt: Array, y: Array, q: float, R: float, n: int = 2) -> tuple[float, float]:
    """(sum ln s, sum e^2 / s) of :func:`filter_pass`'s innovations, in one pass."""
    x, P = diffuse_start(dt, y, q, R, n)
    return chain_sums(dt[n - 1:], y[n:], x, P, q, R)


# -- the likelihood ----------------------------------------------------------------------
@dataclass(frozen=True)
class _Stream:
    """One joint's usable samples: t (s, from the first), dt (s), y (rad), T (median dt).

    ``n`` is the number of states of the chain it is identified with.
    """

    t: Array
    dt: Array
    y: Array
    T: float
    n: int = 2

    @property
    def scale(self) -> float:
        """T^(2n-1): rho = r scale is dimensionless."""
        return self.T ** (2 * self.n - 1)


class _Profile:
    """The concentrated likelihood of a stream as a function of u = ln(r T^(2n-1)).

    Of the whole stream, or of ``blocks`` of it ((start, stop) sample ranges, each from its
    own diffuse start: the blocks' likelihoods add).
    """

    def __init__(self, stream: _Stream, blocks: list[tuple[int, int]] | None = None) -> None:
        self.stream = stream
        self.blocks = [(0, len(stream.y))] if blocks is None else blocks
        self.N = sum(stop - start - stream.n for start, stop in self.blocks)
        self._memo: dict[float, tuple[float, float]] = {}
        self._scans: list[tuple[Array, Array, Array, Array, Array]] | None = None

    def _blocks(self) -> list[tuple[Array, Array, Array, Array, Array]]:
        """Per block: the scan's dt and y (contiguous) and its diffuse start's x, P_R, P_q."""
        if self._scans is None:
            n, dt, y = self.stream.n, self.stream.dt, self.stream.y
            self._scans = [(np.ascontiguousarray(dt[start + n - 1:stop - 1]),
                            np.ascontiguousarray(y[start + n:stop]),
                            *diffuse_parts(dt[start:stop - 1], y[start:stop], n))
                           for start, stop in self.blocks]
        return self._scans

    def sums(self, u: float) -> tuple[float, float]:
        """L = sum(ln s) and M = sum(e^2 / s) of the filter with R = 1, q = r.

        Each block's diffuse start is ``P_R + r P_q`` (:func:`diffuse_parts`, found once)
        and its filter :func:`chain_sums`'s: a pass costs the compiled loop alone.
        """
        if u not in self._memo:
            r = math.exp(u) / self.stream.scale
            L, M = 0.0, 0.0
            none, rows = np.empty(0), np.empty((0, self.stream.n))
            for dt, y, x0, P_R, P_q in self._blocks():
                dL, dM = _chain_filter(dt, y, x0, P_R + r * P_q, r, 1.0, none, none, rows, rows)
                L, M = L + dL, M + dM
            self._memo[u] = (L, M)
        return self._memo[u]

    def interpolated(self, u: float, h: float, step: float) -> float:
        """Return u + step, its sums the parabola's through u - h, u, u + h (known).

        L and M are smooth in u: within |step| < h of u the parabola through the three
        points is exact to about their third difference times |step| / h (below 1e-9 of
        M on the hour): the estimates at Newton's answer cost no pass of their own.
        """
        (Lm, Mm), (L0, M0), (Lp, Mp) = (self.sums(u + k * h) for k in (-1, 0, 1))
        t = step / h

        def parabola(fm: float, f0: float, fp: float) -> float:
            return f0 + 0.5 * t * (fp - fm) + 0.5 * t * t * (fp + fm - 2.0 * f0)

        at = u + step
        if at not in self._memo:
            self._memo[at] = (parabola(Lm, L0, Lp), parabola(Mm, M0, Mp))
        return at

    def known(self) -> list[float]:
        """The u where the sums are known already (found or interpolated)."""
        return list(self._memo)

    def objective(self, u: float) -> float:
        """-ln L at u with sigma^2 = M / N, up to a constant: (N ln(M / N) + L) / 2."""
        L, M = self.sums(u)
        return 0.5 * (self.N * math.log(max(M, 1e-300) / self.N) + L)

    def estimates(self, u: float) -> tuple[float, float]:
        """(q, sigma^2) at u: sigma^2 = M / N, q = r sigma^2."""
        sigma2 = max(self.sums(u)[1], 1e-300) / self.N
        return math.exp(u) / self.stream.scale * sigma2, sigma2


def moment_estimate(stream: _Stream, blocks: Sequence[tuple[int, int]] | None = None
                    ) -> tuple[float, float]:
    """(q, sigma^2) by least squares on the autocovariances of second differences (ALS).

    With the jittered dts, the second difference of mean velocities
    ``a[k] = (y[k+1] - y[k]) / dt[k] - (y[k] - y[k-1]) / dt[k-1]`` has
    ``E a[k]^2 = q (dt[k-1] + dt[k]) / 3 + sigma^2 (1/dt[k]^2 + (1/dt[k] + 1/dt[k-1])^2
    + 1/dt[k-1]^2)``, ``E a[k] a[k+1] = q dt[k] / 6 - sigma^2 (...)``,
    ``E a[k] a[k+2] = sigma^2 / (dt[k] dt[k+1])``; at a uniform T these are
    ``c0 = 2/3 q T^3 + 6 sigma^2``, ``c1 = 1/6 q T^3 - 4 sigma^2``, ``c2 = sigma^2`` (times
    1 / T^2), Odelson, Rajamani, Rawlings 2006. The three sums (over ``blocks``, (start,
    stop) sample ranges, or the whole stream) are fitted with q, sigma^2 >= 0.
    """
    X, b = np.zeros((3, 2)), np.zeros(3)
    for start, stop in [(0, len(stream.y))] if blocks is None else blocks:
        dt, y = stream.dt[start:stop - 1], stream.y[start:stop]
        a = np.diff(np.diff(y) / dt)
        inv = 1.0 / dt
        h0, h1 = dt[:-1], dt[1:]  # a[k] spans dt[k-1] = h0[k], dt[k] = h1[k]
        i0, i1 = inv[:-1], inv[1:]
        X += np.array([
            [np.sum(h0 + h1) / 3.0, np.sum(i1 ** 2 + (i1 + i0) ** 2 + i0 ** 2)],
            [np.sum(h1[:-1]) / 6.0,
             -np.sum(i1[:-1] * (i1[1:] + i1[:-1]) + (i1[:-1] + i0[:-1]) * i1[:-1])],
            [0.0, np.sum(i1[:-2] * i1[1:-1])]])
        b += [np.sum(a * a), np.sum(a[:-1] * a[1:]), np.sum(a[:-2] * a[2:])]
    scale = np.abs(X).max(axis=0)
    solution, _ = scipy.optimize.nnls(X / scale, b)
    q, sigma2 = solution / scale
    return float(q), float(sigma2)


def stride_estimate(stream: _Stream, blocks: Sequence[tuple[int, int]] | None = None
                    ) -> tuple[float, float]:
    """(q, sigma^2) from the variances of the chain's n-th differences at strides 1, 2, 4, ...

    At a uniform T the n-th difference at stride m of the chain of n integrators (white
    noise of intensity q on its last state, encoder noise sigma) has the variance::

        var = c_n q (m T)^(2n-1) + binom(2n, n) sigma^2

    with ``c_n`` the integral of the square of the cardinal B-spline of order n
    (:func:`_spline_energy`: 2/3 for n = 2, 11/20 for n = 3). The strides reach the time
    scales where q shows when ``q T^(2n-1)`` is far below ``sigma^2``, which
    :func:`moment_estimate`'s lags at stride 1 cannot resolve; the variances are fitted
    with relative weights, q and sigma^2 >= 0. Over ``blocks`` ((start, stop) sample
    ranges, differences within each) or the whole stream. A start for the search only.
    """
    n, T = stream.n, stream.T
    spans = [(0, len(stream.y))] if blocks is None else blocks
    shortest = min(stop - start for start, stop in spans)
    rows, variances = [], []
    m = 1
    while n * m < shortest // 8:
        total, count = 0.0, 0
        for start, stop in spans:
            d = stream.y[start:stop]
            for _ in range(n):
                d = d[m:] - d[:-m]
            total, count = total + float(np.dot(d, d)), count + len(d)
        rows.append([_spline_energy(n) * (m * T) ** (2 * n - 1), math.comb(2 * n, n)])
        variances.append(total / count)
        m *= 2
    if not rows or not min(variances) > 0:
        return 0.0, 0.0
    weight = 1.0 / np.array(variances)
    X = np.array(rows) * weight[:, None]
    scale = np.abs(X).max(axis=0)
    solution, _ = scipy.optimize.nnls(X / scale, np.ones(len(variances)))
    q, sigma2 = solution / scale
    return float(q), float(sigma2)


def _spline_energy(n: int) -> float:
    """The integral of the squared cardinal B-spline of order n: M_2n(n), the centre of order 2n.

    ``M_2n(n) = sum_k (-1)^k binom(2n, k) (n - k)^(2n-1) / (2n-1)!`` over k = 0..n-1.
    """
    return sum((-1) ** k * math.comb(2 * n, k) * (n - k) ** (2 * n - 1)
               for k in range(n)) / math.factorial(2 * n - 1)


def _rho_start(q: float, sigma2: float, scale: float) -> float:
    """The search's start of a (q, sigma^2) estimate: u = ln(q scale / sigma^2), in bounds.

    Within LOG_RHO_BOUNDS.
    """
    rho = q * scale / sigma2 if sigma2 > 0 else RHO_BOUNDS[1]
    lo, hi = LOG_RHO_BOUNDS
    return min(max(math.log(max(rho, RHO_BOUNDS[0])), lo), hi)


def search_starts(profile: _Profile) -> list[float]:
    """Where the search may start, in u: estimates of the optimum, the likeliest taken.

    The strides' moment estimate (:func:`stride_estimate`) and, for white acceleration,
    :func:`moment_estimate`'s, each over the profile's blocks. Neither decides the answer: the
    search starts from the one of least -ln L and finds the optimum of its bracket.
    """
    stream = profile.stream
    starts = [_rho_start(*stride_estimate(stream, profile.blocks), stream.scale)]
    if stream.n == 2:
        starts.append(_rho_start(*moment_estimate(stream, profile.blocks), stream.scale))
    return list(dict.fromkeys(starts))


#: the search's grid: half decades in rho; the whole search spans GRID_SPAN of them each way
GRID_STEP = 0.5 * math.log(10.0)
GRID_SPAN = 4


def _grid(profile: _Profile, u0: float, span: int) -> tuple[list[float], list[float]]:
    """The grid u0 +- span half decades and its -ln L, widened over plateaus (see _search).

    It grows by a decade at an end while that end is the least or within FLAT of it, up
    to RHO_BOUNDS.
    """
    lo, hi = LOG_RHO_BOUNDS
    step = GRID_STEP
    grid = sorted({min(max(u0 + i * step, lo), hi) for i in range(-span, span + 1)})
    values = [profile.objective(u) for u in grid]
    while True:
        least = min(values)
        if grid[0] > lo and values[0] - least < FLAT:
            grid.insert(0, max(grid[0] - 2 * step, lo))
            values.insert(0, profile.objective(grid[0]))
        elif grid[-1] < hi and values[-1] - least < FLAT:
            grid.append(min(grid[-1] + 2 * step, hi))
            values.append(profile.objective(grid[-1]))
        else:
            break
    return grid, values


def _search(profile: _Profile, u0: float) -> float:
    """The u that minimizes the profile: half decades around u0, widened, then Brent.

    The grid spans u0 +- 2 decades (GRID_SPAN half decades) and grows by a decade at an
    end while that end is the least or within FLAT of it (a plateau: the likelihood
    cannot tell sigma, or q, from 0 there), up to RHO_BOUNDS; Brent then refines between
    the neighbours of the least.
    """
    grid, values = _grid(profile, u0, GRID_SPAN)
    return _brent(profile, grid, values)


def _brent(profile: _Profile, grid: list[float], values: list[float]) -> float:
    """Brent's minimum of the profile between the neighbours of the grid's least."""
    best = int(np.argmin(values))
    a, b = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    result = scipy.optimize.minimize_scalar(profile.objective, bounds=(a, b), method='bounded',
                                            options={'xatol': 1e-5})
    u = float(result.x)
    return u if profile.objective(u) <= values[best] else grid[best]


def _search_near(profile: _Profile, starts: Sequence[float]) -> tuple[float, float | None]:
    """The u that minimizes the profile, from the likeliest of ``starts``: (u, at).

    The grid of :func:`_search` with one half decade each way of the start (widened as
    there: the plateaus are followed alike), then Newton's method (:func:`_newton`) from
    the vertex of the parabola through the least and its neighbours, within them; ``at``
    as :func:`_newton` returns it. Where the least is at a bound of the search range, or
    Newton's method does not settle within the neighbours, Brent's method refines between
    them as :func:`_search` does (``at`` None).
    """
    u0 = min(starts, key=profile.objective)
    grid, values = _grid(profile, u0, 1)
    best = int(np.argmin(values))
    if 0 < best < len(grid) - 1:
        a, b = grid[best - 1], grid[best + 1]
        start, ratio = _refined_start(profile, grid[best - 1:best + 2],
                                      values[best - 1:best + 2])
        found = _newton(profile, start, (a, b), b - a, ratio)
        if found is not None and profile.objective(found[0]) <= values[best]:
            return found
    return _brent(profile, grid, values), None


def _refined_start(profile: _Profile, u: Sequence[float], f: Sequence[float]
                   ) -> tuple[float, float | None]:
    """Newton's start in a bracket of three points (the middle least), and f3 / f2 there.

    The parabola's vertex through them is off by about the profile's asymmetry over the
    bracket (0.05 to 0.6 in u on bags/); with the profile at the vertex too, the cubic
    through the four points has its minimum nearer, where Newton's method needs one step
    fewer, and its third over its second derivative there estimates the profile's (what
    :func:`_newton` judges its first step's error by). The vertex and None where the
    cubic has no minimum inside the bracket.
    """
    v = _vertex(u, f)
    if not u[0] < v < u[2] or v == u[1]:
        return v, None
    x = np.array([*u, v])
    c3, c2, c1, _ = np.polyfit(x - u[1], np.array([*f, profile.objective(v)]), 3)
    # the cubic's derivative 3 c3 d^2 + 2 c2 d + c1 = 0 where its second derivative is > 0
    roots = np.roots([3.0 * c3, 2.0 * c2, c1]) if c3 != 0 else np.array([-c1 / (2.0 * c2)])
    inside = [float(r.real) for r in roots if abs(r.imag) == 0
              and 6.0 * c3 * r.real + 2.0 * c2 > 0 and u[0] < r.real + u[1] < u[2]]
    if not inside:
        return v, None
    d = inside[0]
    return d + u[1], 6.0 * c3 / (6.0 * c3 * d + 2.0 * c2)


def _vertex(u: Sequence[float], f: Sequence[float]) -> float:
    """The vertex of the parabola through three points (u[0] < u[1] < u[2], f[1] least)."""
    a, b, c = u
    fa, fb, fc = f
    num = (b - a) ** 2 * (fb - fc) - (b - c) ** 2 * (fb - fa)
    den = (b - a) * (fb - fc) - (b - c) * (fb - fa)
    return b - 0.5 * num / den if den != 0 else b


#: a stream of more samples than this is searched on a subset first: SUBSET_BLOCKS blocks
#: spread evenly over it, SUBSET_SAMPLES samples in all (see :func:`_optimum`)
SUBSET_FROM = 400_000
SUBSET_SAMPLES = 100_000
SUBSET_BLOCKS = 10
#: Newton's steps on a profile: central differences over NEWTON_H in u, done when a step
#: is below NEWTON_TOL or NEWTON_SE standard errors of u, at most NEWTON_STEPS of them
NEWTON_H = 0.01
NEWTON_TOL = 1e-5
NEWTON_SE = 1e-2
NEWTON_STEPS = 6


def _optimum(profile: _Profile, subset_of: Callable[[], _Profile] | None = None
             ) -> tuple[float, float | None]:
    """The u that minimizes the whole stream's profile: (u, at).

    The profile is known at ``at`` and ``at +- NEWTON_H``, a Newton step from u
    (:func:`_standard_errors` takes its differences there); ``at`` is None where Brent's
    method found u.

    A stream of at most SUBSET_FROM samples is searched whole from the likeliest of its
    starts (:func:`_search_near`). A longer one: that search runs on SUBSET_BLOCKS blocks
    spread evenly over it (SUBSET_SAMPLES in all: the same noise, a tenth or less of the
    cost), and from the subset's optimum Newton's method on the whole stream's profile
    (:func:`_newton`, steps of at most 10 NEWTON_H) finds the whole stream's own. The
    subset only picks the start: the answer is the whole log's optimum, where a check on
    the whole log settles. Where the subset cannot separate q from sigma, or Newton's
    method does not settle (a profile not convex there), the whole stream is searched as
    :func:`_search` does, from the subset's likeliest start. ``subset_of``: the subset's
    profile (its sums known where it was searched before), else :func:`_subset`'s.
    """
    if profile.N <= SUBSET_FROM:
        return _search_near(profile, search_starts(profile))
    subset = _subset(profile.stream) if subset_of is None else subset_of()
    begin = search_starts(subset)
    u, at = _search_near(subset, begin)
    se_q, se_sigma = (_standard_errors(subset, u) if at is None
                      else _standard_errors(subset, at, NEWTON_H))
    u0 = min(begin, key=subset.objective)
    if (se_q is None or se_sigma is None or se_q > MAX_SE_LOG_Q
            or se_sigma > MAX_SE_LOG_SIGMA):
        return _search(profile, u0), None
    rise = None  # the subset's curvature, scaled to the whole: its first step needs no f(u)
    if at is not None:
        rise = (subset.objective(at - NEWTON_H) + subset.objective(at + NEWTON_H)
                - 2.0 * subset.objective(at)) * profile.N / subset.N
    found = _newton(profile, u, LOG_RHO_BOUNDS, 10 * NEWTON_H, rise=rise)
    return (_search(profile, u0), None) if found is None else found


def _subset(stream: _Stream) -> _Profile:
    """The profile of SUBSET_BLOCKS blocks spread evenly over ``stream``, SUBSET_SAMPLES in all.

    The same blocks for every chain of the same samples: the subsets' likelihoods of two
    models compare (:func:`_profile_log_likelihood` conditions each block on its first
    ``given`` readings).
    """
    size = SUBSET_SAMPLES // SUBSET_BLOCKS
    starts = np.linspace(0, len(stream.y) - size, SUBSET_BLOCKS).astype(int)
    return _Profile(stream, [(int(a), int(a) + size) for a in starts])


def _newton(profile: _Profile, u: float, bounds: tuple[float, float], max_step: float,
            f3_over_f2: float | None = None, rise: float | None = None
            ) -> tuple[float, float] | None:
    """Newton's method on the profile from u, within ``bounds``: (the optimum, at) or None.

    The derivatives by central differences over NEWTON_H at each centre, steps of at most
    ``max_step``; ``at`` is the last centre (the profile is known there and NEWTON_H each
    side). The central differences move the optimum by about NEWTON_H^2 / 6 times the
    profile's third over its second derivative (2e-5 in ln r). Done when a step is below
    the tolerance, the larger of NEWTON_TOL and NEWTON_SE standard errors of u (1 / sqrt
    of the curvature), or when the step's own error is below a tenth of it: Newton's
    error after a step s is about |f3 / (2 f2)| s^2 (f2, f3 the profile's second and
    third derivatives; f3 / f2 from the change of the curvature between the last two
    centres, or of the slope where the last one's curvature was not measured, or
    ``f3_over_f2`` before there are two), so the step is taken without three more passes
    to confirm it. Its sums from the parabola through the last centre's three points
    (:meth:`_Profile.interpolated`). ``rise``: the curvature at u times NEWTON_H^2, known
    closely enough for a first step (then two passes, not three: the slope alone; that
    step is not taken as the answer). None when a centre leaves ``bounds``, the profile
    is not convex there, or NEWTON_STEPS steps do not settle.
    """
    lo, hi = bounds
    h = NEWTON_H
    ratio = f3_over_f2
    last: tuple[float, float, float, bool] | None = None  # u, slope, rise, rise measured
    for _ in range(NEWTON_STEPS):
        if not lo + h <= u <= hi - h:
            return None
        fm, fp = profile.objective(u - h), profile.objective(u + h)
        measured = last is not None or rise is None
        if measured:
            rise = fm + fp - 2.0 * profile.objective(u)
        if rise is None or not rise > 0:
            return None
        slope = (fp - fm) / (2.0 * h)
        step = -h * h * slope / rise
        tol = max(NEWTON_TOL, NEWTON_SE * h / math.sqrt(rise))
        if last is not None and u != last[0]:
            if last[3]:  # the change of the curvature
                ratio = (rise - last[2]) / (u - last[0]) / rise
            else:  # the slopes' secant is the curvature half way
                half = (slope - last[1]) / (u - last[0]) * h * h
                ratio = 2.0 * (rise - half) / (u - last[0]) / rise
        if measured and (abs(step) < tol or (ratio is not None and abs(step) < h
                                             and 0.5 * abs(ratio) * step * step < 0.1 * tol)):
            return profile.interpolated(u, h, step), u
        last = (u, slope, rise, measured)
        u += max(min(step, max_step), -max_step)
    return None


def _standard_errors(profile: _Profile, u: float, h: float = 0.05
                     ) -> tuple[float | None, float | None]:
    """(se ln q, se ln sigma) from the Hessian of -ln L in (a = ln r, b = ln sigma^2).

    ``-ln L = (N b + L(a) + e^-b M(a)) / 2`` has ``f_bb = N / 2`` and ``f_ab = -N beta / 2``
    at ``b = ln(M / N)``, with ``beta = (ln M)'`` the slope of ln sigma^2 along the profile;
    the profile's curvature is ``kappa = f_aa - f_ab^2 / f_bb``. Inverting the Hessian::

        var a = 1 / kappa,   cov(a, b) = beta / kappa,   var b = 2 / N + beta^2 / kappa
        var ln q = (1 + beta)^2 / kappa + 2 / N,   var ln sigma = var b / 4

    kappa and beta by central differences over a step that grows (``h``, 0.05 unless
    given, to 3.2 in ln r) until the profile rises measurably, so a flat profile gives a
    large error, not none.
    """
    lo, hi = LOG_RHO_BOUNDS
    N = profile.N
    while True:
        c = min(max(u, lo + h), hi - h)
        fm, f0, fp = (profile.objective(c + k * h) for k in (-1, 0, 1))
        if fm + fp - 2 * f0 > 1e-4 or h >= 3.2:  # a rise of 1e-4 in -ln L, well above rounding
            break
        h *= 4.0
    kappa = (fm + fp - 2 * f0) / h ** 2
    beta = (math.log(profile.sums(c + h)[1]) - math.log(profile.sums(c - h)[1])) / (2 * h)
    if not (math.isfinite(kappa) and math.isfinite(beta)) or kappa <= 0:
        return None, None
    var_q = (1.0 + beta) ** 2 / kappa + 2.0 / N
    var_sigma = (2.0 / N + beta ** 2 / kappa) / 4.0
    return math.sqrt(var_q), math.sqrt(var_sigma)


def _deviance_bound(profile: _Profile, u: float, end: float) -> float:
    """The first u' from u toward end where 2 (f(u') - f(u)) = 3.84 (95 %), or end if none.

    f is the profile (u its optimum). The points of the profile known already bracket the
    crossing where one of them is beyond it (else end, when it is not beyond either);
    Brent's method then finds the root, to 1e-3 in u, of the signed root deviance
    ``sqrt(2 (f(u') - f(u))) - sqrt(3.84)``, nearly linear in u' where the profile is nearly
    a parabola: the same root as the deviance's, in a few passes.

    A u' where the filter's variances break down in floats (a NaN objective: white_jerk's
    covariance at rho ~ e^32 across a gap of seconds) counts as beyond the bound.
    """
    f0 = profile.objective(u)
    level = math.sqrt(float(_chi2_quantile(0.95, 1)))

    def beyond(x: float) -> float:  # > 0 beyond the bound
        with np.errstate(invalid='ignore', divide='ignore'):  # the log of a lost variance
            value = profile.objective(x)
        return math.sqrt(max(2.0 * (value - f0), 0.0)) - level if math.isfinite(value) else level

    if end == u:
        return end
    near, far = u, end  # the points known already, from u outward, up to the first beyond
    for x in sorted((x for x in profile.known() if min(u, end) < x < max(u, end)),
                    key=lambda x: abs(x - u)):
        if beyond(x) > 0:
            far = x
            break
        near = x
    if far == end and beyond(end) <= 0:
        return end
    return float(scipy.optimize.brentq(beyond, near, far, xtol=1e-3))


# -- the pieces of the report -------------------------------------------------------------
def quantization_step(position: ArrayLike) -> float | None:
    """The encoder step D (rad) if the positions sit on ``offset + n D``, else None.

    D comes from the smallest nonzero steps between samples (their mean within 50 % of the
    least), refined by least squares on the counts; the lattice holds when more than 99 % of
    the positions are within 1e-6 D of it.
    """
    y = np.asarray(position, dtype=np.float64)
    finite = np.isfinite(y)
    if not finite.all():
        y = y[finite]
    del finite
    steps = np.diff(y)
    np.abs(steps, out=steps)
    steps = steps[steps > 0]
    if len(steps) == 0:
        return None
    least = steps.min()
    D = float(np.mean(steps[steps < 1.5 * least]))
    del steps
    rel = y - y[0]  # each product as (y - y[0]) op ..., in numpy's order: the same floats
    work = np.empty_like(rel)
    for _ in range(2):  # counts from D, D from the counts
        counts = np.round(np.divide(rel, D, out=work), out=work)
        if not np.any(counts):
            return None
        num = np.sum(counts * rel)
        D = float(num / np.sum(np.multiply(counts, counts, out=work)))
    off = np.divide(rel, D, out=rel)
    on = np.abs(np.subtract(off, np.round(off, out=work), out=work), out=work)
    return D if np.mean(on <= LATTICE_TOLERANCE) > LATTICE_FRACTION else None


def whiteness(nu: ArrayLike, lags: int = WHITENESS_LAGS) -> Whiteness:
    """The autocorrelation and NIS figures of normalized innovations nu (see Whiteness)."""
    v = np.asarray(nu, dtype=np.float64)
    N = len(v)
    energy = float(np.dot(v, v))
    K = min(lags, N - 1)
    products = _lag_products(v, K)  # sum(v[k] v[k+j]) for j = 1..K, in one pass
    acf = tuple(float(products[j - 1] / energy) if energy > 0 else 0.0 for j in range(1, K + 1))
    band = Z95 / math.sqrt(N)
    outside = float(np.mean(np.abs(acf) > band)) if K > 0 else 0.0
    windows = np.array_split(v * v, min(NIS_WINDOWS, N))
    sizes = np.array([len(w) for w in windows] + [N])
    low, high = _nis_bands(sizes)  # one call for every window (and the whole)
    means = np.array([np.mean(w) for w in windows])
    misses = ~((low[:-1] <= means) & (means <= high[:-1]))
    return Whiteness(autocorrelation=acf, band=band, outside=outside,
                     nis_mean=energy / N, nis_band=(float(low[-1]), float(high[-1])),
                     nis_windows_outside=float(np.mean(misses)))


@njit
def _lag_products(v: Array, K: int) -> Array:
    """sum_k v[k] v[k+j] for j = 1..K (K >= 0), each summed in k's order, v read once."""
    out = np.zeros(max(K, 0))
    N = v.shape[0]
    for k in range(N):
        vk = v[k]
        for j in range(1, min(K, N - 1 - k) + 1):
            out[j - 1] += vk * v[k + j]
    return out


def nis_band(n: int) -> tuple[float, float]:
    """The 95 % band of the mean of n squared standard normals: chi2(n) / n quantiles."""
    low, high = _nis_bands(np.array([n]))
    return float(low[0]), float(high[0])


def _chi2_quantile(p: float | Array, n: float | Array) -> Array:
    """chi2(n)'s p quantile, as scipy.stats.chi2.ppf computes it (2 gammaincinv(n / 2, p)).

    scipy.special, not scipy.stats: importing scipy.stats costs a command about a second.
    """
    return np.asarray(2.0 * scipy.special.gammaincinv(np.asarray(n) / 2.0, p), dtype=np.float64)


def _nis_bands(n: Array) -> tuple[Array, Array]:
    """:func:`nis_band` of each n at once: (lows, highs)."""
    bands = _chi2_quantile(np.array([[0.025], [0.975]]), n[None, :]) / n[None, :]
    return bands[0], bands[1]


def predicted_std(q: float, sigma: float, dt: float, model: JointModel | None = None
                  ) -> Array:
    """sqrt(diag(P)) (rad, rad/s, ...) of the steady-state Kalman filter at dt (s).

    ``model`` (default the white-acceleration one), zoh, Van Loan Qd and the DARE
    (:func:`~joint_observer.core.linear.design.steady_state_kalman`); q the model's noise
    intensity, sigma in rad, both > 0.
    """
    model = WhiteAcceleration() if model is None else model
    design = steady_state_kalman(model.discretize(dt), model.discrete_process_noise(q, dt),
                                 [[sigma ** 2]])
    return np.sqrt(np.maximum(np.diag(design.P), 0.0))


def predicted_velocity_std(q: float, sigma: float, dt: float) -> float:
    """sqrt(P[1, 1]) (rad/s) of the white-acceleration filter at dt (s) (:func:`predicted_std`).

    q in (rad/s^2)^2 s, sigma in rad, both > 0.
    """
    return float(predicted_std(q, sigma, dt)[VELOCITY])


def innovations(stamps_ns: ArrayLike, position: ArrayLike, q: float, sigma: float, *,
                model: type[JointModel] = WhiteAcceleration) -> Array:
    """Normalized innovations e / sqrt(S) (dimensionless) of the kinematic filter.

    The filter of ``model`` (a chain of n integrators) with q (its noise intensity) and
    sigma (rad) over the usable samples of the stream, from the diffuse start at its first
    n: one per sample from the (n+1)-th on. White with unit variance when q and sigma are
    the joint's.
    """
    stream, _ = _usable(stamps_ns, position, n=chain_states(model))
    return _stream_innovations(stream, q, sigma)


def _stream_innovations(stream: _Stream, q: float, sigma: float) -> Array:
    """:func:`innovations` of a usable stream (none with too few samples, or no sigma)."""
    if len(stream.y) <= stream.n or not (q >= 0 and sigma > 0):
        return np.zeros(0)
    return _innovations_of(stream, q, sigma)


def judge_whiteness(tuning: JointTuning, stamps_ns: ArrayLike, position: ArrayLike, *,
                    model: type[JointModel] = WhiteAcceleration) -> tuple[JointTuning, Array]:
    """A tuning of :func:`identify_joint_models` with ``report=False``, its whiteness judged.

    ``stamps_ns`` and ``position`` are the joint's samples it was identified on, ``model``
    its model. Returns the tuning with ``whiteness`` (as :func:`identify_joint` gives it)
    and the normalized innovations it was judged on (:func:`innovations`); a tuning judged
    already, or of a joint not identified (no q: its spread only), as it is, with none.
    """
    return _judge(tuning, lambda: innovations(stamps_ns, position, tuning.q_used,
                                              tuning.sigma_used, model=model))


def judge_prepared(tuning: JointTuning, joint: PreparedJoint,
                   model: type[JointModel] = WhiteAcceleration) -> tuple[JointTuning, Array]:
    """:func:`judge_whiteness` of the tuning of a :func:`prepare_joint`'s joint.

    Its usable samples as they were prepared: the same innovations, without taking them
    from the stream again.
    """
    stream = dataclasses.replace(joint.stream, n=chain_states(model))
    return _judge(tuning, lambda: _stream_innovations(stream, tuning.q_used, tuning.sigma_used))


def _judge(tuning: JointTuning, normalized: Callable[[], Array]) -> tuple[JointTuning, Array]:
    """The tuning with its whiteness judged on ``normalized()``'s innovations, and those."""
    if tuning.whiteness is not None or not tuning.q_used > 0:
        return tuning, np.zeros(0)
    nu = normalized()
    return dataclasses.replace(tuning, whiteness=whiteness(nu) if len(nu) > 1 else None), nu


def chain_states(model: type[JointModel]) -> int:
    """The number of states of a model that is a chain of integrators without input.

    Raises:
        IdentificationError: ``model`` is not such a chain (it has dynamics or an input).

    """
    try:
        m = model()  # type: ignore[call-arg]  # a chain has no parameters
    except TypeError:
        m = None
    n = 0 if m is None else m.n_states
    if m is None or not (np.array_equal(m.A, np.eye(n, k=1)) and not np.any(m.B)):
        msg = (f'the identification fits a chain of integrators without input '
               f'(white_acceleration, white_jerk); {model.name} is not one')
        raise IdentificationError(msg)
    return n


# -- the whole joint -------------------------------------------------------------------------
def _usable(stamps_ns: ArrayLike, position: ArrayLike, effort: ArrayLike | None = None, *,
            n: int = 2, like: _Stream | None = None) -> tuple[_Stream, Array | None]:
    """The samples with a finite position in stamp order, each stamp after the previous one.

    The effort, in the same order, plays no part in which samples are kept: q and sigma
    are identified from the positions alone, and a NaN effort (ros2_control's for a joint
    without an effort interface) leaves the sample in (the dynamics fit takes the
    samples whose effort is finite). ``like``: the usable stream of another joint of the
    very same stamps, every one of them kept (:func:`prepare_joint` checks): where this
    joint's readings are all finite too, its times (t, dt, T) are taken, not computed
    again (the same floats).
    """
    stamps = np.asarray(stamps_ns)
    y = np.asarray(position, dtype=np.float64)
    if stamps.ndim != 1 or y.shape != stamps.shape:
        msg = (f'stamps_ns and position must be 1-D of one length; found shapes '
               f'{stamps.shape} and {y.shape}')
        raise IdentificationError(msg)
    if stamps.size and not np.issubdtype(stamps.dtype, np.integer):
        msg = f'stamps_ns must be integer nanoseconds; found dtype {stamps.dtype}'
        raise IdentificationError(msg)
    u = None if effort is None else np.asarray(effort, dtype=np.float64)
    if u is not None and u.shape != y.shape:
        msg = f'effort must have the shape of position {y.shape}; found {u.shape}'
        raise IdentificationError(msg)
    stamps = stamps.astype(np.int64, copy=False)  # read only: no copy of int64 stamps
    if like is not None and np.isfinite(y).all():
        return dataclasses.replace(like, y=np.ascontiguousarray(y), n=n), u
    steps = np.diff(stamps)
    if np.all(steps > 0) and np.isfinite(y).all():  # every sample, in order: no copy by index
        kept, y = stamps, np.ascontiguousarray(y)
    else:
        order = np.argsort(stamps, kind='stable')
        order = order[np.isfinite(y[order])]
        order = (order[np.concatenate([[True], np.diff(stamps[order]) > 0])] if len(order)
                 else order)
        kept, y, u = stamps[order], y[order], None if u is None else u[order]
        steps = np.diff(kept)
    t = (kept - (kept[0] if len(kept) else 0)) / NS_PER_S
    dt = steps / NS_PER_S  # from the integer steps: one dt, one float
    T = float(np.median(dt)) if len(dt) else 0.0
    return _Stream(t=t, dt=dt, y=y, T=T, n=n), u


def _still(name: str, stream: _Stream, dropped: int, D: float | None, reason: str
           ) -> JointTuning:
    """The report of a joint whose noise cannot be identified: spread only, no q."""
    y = stream.y
    spread = float(np.std(y)) if len(y) > 1 else 0.0
    sigma = math.sqrt(spread ** 2 + quantization_variance(D)) if D is not None else spread
    return JointTuning(
        name=name, samples=len(y), dropped=dropped,
        rate=1.0 / stream.T if stream.T > 0 else 0.0, moves=False, sigma=sigma,
        quantization=D, sigma_beyond_quantization=None if D is None else spread,
        q=0.0, se_log_q=None, se_log_sigma=None, separable=False, note=reason,
        damping=None, gain=None, se_damping=None, se_gain=None, dynamics_r2=None,
        dynamics_note='the joint does not move enough', predicted_velocity_std=None,
        whiteness=None, q_used=0.0, sigma_used=sigma)


def _separability_note(profile: _Profile, u: float, se_q: float | None,
                       se_sigma: float | None) -> tuple[bool, str]:
    """(separable, note): which of q and sigma the data cannot pin, and the bound instead."""
    lo, hi = LOG_RHO_BOUNDS
    n = profile.stream.n
    noise = _NOISE_NAMES.get(n, f'derivative {n} noise')
    unit = f'(rad/s^{n})^2 s'
    sigma_lost = se_sigma is None or se_sigma > MAX_SE_LOG_SIGMA
    q_lost = se_q is None or se_q > MAX_SE_LOG_Q
    notes = []
    if sigma_lost:
        sigma_up = math.sqrt(profile.estimates(_deviance_bound(profile, u, lo))[1])
        se = 'inf' if se_sigma is None else f'{se_sigma:.2g}'
        notes.append(f'sigma is not identifiable (se of ln sigma {se}): the encoder noise is '
                     f'hidden under the {noise}; sigma < {sigma_up:.3g} rad (95 %)')
    if q_lost:
        q_up = profile.estimates(_deviance_bound(profile, u, hi))[0]
        se = 'inf' if se_q is None else f'{se_q:.2g}'
        notes.append(f'q is not identifiable (se of ln q {se}): the {noise} is '
                     f'hidden under the encoder noise; q < {q_up:.3g} {unit} (95 %)')
    if sigma_lost and not q_lost:
        notes.append('q is identified')
    if q_lost and not sigma_lost:
        notes.append('sigma is identified')
    return not notes, '; '.join(notes)


def _used_noise(profile: _Profile, u: float, se_q: float | None, se_sigma: float | None,
                D: float | None) -> tuple[float, float, str]:
    """(q, sigma, note) a filter takes: the estimates at u, or the rule's where not identified.

    Not identified is what :func:`_separability_note` calls not identifiable: the standard
    error of ln q above MAX_SE_LOG_Q (of ln sigma above MAX_SE_LOG_SIGMA), or none (a flat
    likelihood). The estimate is then any value in a wide interval, down to the search
    range's end (q = 2e-23 on a wheel at constant speed), and no filter should run on it:

    - sigma not identified (hidden under the motion): the upper end of its 95 % profile
      likelihood interval, with the q of that point of the profile (the largest encoder
      noise the data do not refuse), at least D / sqrt(12) on a lattice of step D;
    - q not identified (hidden under the encoder noise): the upper end of its 95 %
      interval (the largest q the data do not refuse), and at least the q of
      rho = q T^(2n-1) / sigma^2 = FOLLOW_SAMPLES^(-2n): a chain of n integrators with noise
      ratio rho has its bandwidth at rho^(1/(2n)) rad per sample, so with 1 / FOLLOW_SAMPLES
      rad per sample a change of velocity of any size is followed within a few
      FOLLOW_SAMPLES samples (the filter is linear: the fraction of a change still missing
      after k samples does not depend on its size).
    """
    lo, hi = LOG_RHO_BOUNDS
    q, sigma2 = profile.estimates(u)
    q_lost = se_q is None or se_q > MAX_SE_LOG_Q
    sigma_lost = se_sigma is None or se_sigma > MAX_SE_LOG_SIGMA
    n = profile.stream.n
    unit = f'(rad/s^{n})^2 s'
    notes = []
    if sigma_lost:
        q, sigma2 = profile.estimates(_deviance_bound(profile, u, lo))
        how = 'the upper end of its 95 % interval'
        if D is not None and sigma2 < quantization_variance(D):
            sigma2 = quantization_variance(D)
            how = f'the quantization D / sqrt(12) (D {D:.3g} rad)'
        notes.append(f'sigma not identified: uses sigma {math.sqrt(sigma2):.3g} rad, {how}')
    elif q_lost:
        q, sigma2 = profile.estimates(_deviance_bound(profile, u, hi))
    if q_lost:
        floor = FOLLOW_SAMPLES ** (-2 * n) * sigma2 / profile.stream.scale
        how = 'the upper end of its 95 % interval'
        if floor > q:
            q, how = floor, (f'the floor of a filter that follows a change of velocity '
                             f'(bandwidth 1/{FOLLOW_SAMPLES:g} rad per sample)')
        notes.append(f'q not identified: uses q {q:.3g} {unit}, {how}')
    elif sigma_lost:
        notes.append(f"with q {q:.3g} {unit} (that end's)")
    return q, math.sqrt(sigma2), '; '.join(notes)


def log_likelihood(stamps_ns: ArrayLike, position: ArrayLike, q: float, sigma: float, *,
                   model: type[JointModel] = WhiteAcceleration, given: int | None = None
                   ) -> float:
    """The log-likelihood ln p(y[given:] | y[:given]) (nats) of ``model``'s filter at q, sigma.

    Over the usable samples of the stream (as :func:`identify_joint` keeps them), from the
    diffuse start at its first n (the chain's states): the Gaussian log-density of the
    innovations, ``-1/2 sum(ln(2 pi S) + e^2 / S)``. ``given`` (default n, at least n)
    readings are conditioned on: two chains' likelihoods compare on the same readings when
    both are given the longer chain's n. NaN with no sample after ``given`` or sigma not > 0.

    Raises:
        IdentificationError: ``given`` is below the chain's n, or as :func:`identify_joint`.

    """
    stream, _ = _usable(stamps_ns, position, n=chain_states(model))
    given = stream.n if given is None else given
    if given < stream.n:
        msg = f"given must be at least the chain's {stream.n} states; found {given}"
        raise IdentificationError(msg)
    if len(stream.y) <= given or not (q >= 0 and sigma > 0):
        return math.nan
    e, s = filter_innovations(stream.dt, stream.y, q, sigma ** 2, stream.n)
    e, s = e[given - stream.n:], s[given - stream.n:]
    return float(-0.5 * np.sum(np.log(2.0 * math.pi * s) + e * e / s))


def _profile_log_likelihood(profile: _Profile, u: float, given: int) -> float:
    """:func:`log_likelihood` at the estimates at u (q, sigma^2), from the profile's sums.

    The filter with R = sigma^2 and q = r sigma^2 is the R = 1 filter's scaled: the same
    innovations, variances sigma^2 s. So over y[n:] the log-density is
    ``-(N ln(2 pi sigma^2) + L + M / sigma^2) / 2`` from the sums the search already has
    (no pass over the stream); the readings before ``given`` are taken out by a pass over
    the first ``given`` alone. Equal to :func:`log_likelihood`'s pass to rounding. Of a
    profile of blocks (:func:`_subset`): the sum over the blocks of ln p(block[given:] |
    block[:given]), each block's first ``given`` taken out so.
    """
    stream = profile.stream
    n = stream.n
    if given < n:
        msg = f"given must be at least the chain's {n} states; found {given}"
        raise IdentificationError(msg)
    if min(stop - start for start, stop in profile.blocks) <= given:
        return math.nan
    L, M = profile.sums(u)
    q, sigma2 = profile.estimates(u)
    total = -0.5 * (profile.N * math.log(2.0 * math.pi * sigma2) + L + M / sigma2)
    for start, _ in profile.blocks if given > n else ():  # y[n:given], conditioned on
        e, s = filter_innovations(stream.dt[start:start + given - 1],
                                  stream.y[start:start + given], q, sigma2, n)
        total += 0.5 * float(np.sum(np.log(2.0 * math.pi * s) + e * e / s))
    return total


def identify_joint(stamps_ns: ArrayLike, position: ArrayLike, effort: ArrayLike | None = None,
                   *, name: str = '', model: type[JointModel] = WhiteAcceleration,
                   given: int | None = None) -> JointTuning:
    """Identify sigma (rad), q and, with effort (N m), d and b of one joint.

    q is the intensity of the white noise on ``model``'s last state: the acceleration's
    ((rad/s^2)^2 s) for white_acceleration, the jerk's ((rad/s^3)^2 s) for white_jerk.
    ``stamps_ns`` (T,) integer ns, ``position`` (T,) rad, ``effort`` (T,) N m or None;
    non-finite samples and repeated stamps are left out. A joint with fewer than
    MIN_SAMPLES samples or MIN_DISTINCT positions gets a report of its spread only.
    ``given``: also the log-likelihood of the readings after the first ``given`` at the
    identified q and sigma (``log_likelihood``; at least the chain's n), from the search's
    own sums.

    Raises:
        IdentificationError: the arrays are not 1-D of one length, the stamps not
            integers, ``model`` is no chain of integrators without input, or ``given``
            is below the chain's n.

    """
    return identify_joint_models(stamps_ns, position, effort, name=name, models=(model,),
                                 given=given)[0]


def identify_joint_models(stamps_ns: ArrayLike, position: ArrayLike,
                          effort: ArrayLike | None = None, *, name: str = '',
                          models: Sequence[type[JointModel]] = (WhiteAcceleration,),
                          given: int | None = None, report: bool = True,
                          quantization: float | str | None = FIND, subset: bool = False
                          ) -> tuple[JointTuning, ...]:
    """:func:`identify_joint` of one joint for each of ``models``, in their order.

    What does not depend on the model is found once for all (:func:`prepare_joint`: the
    usable samples, the quantization step, the distinct positions, and d and b, the
    dynamics fit taking the positions and the effort alone). ``report=False``: no pass for
    the innovations' whiteness (None), for a caller that keeps one model's tunings and
    judges those alone (:func:`judge_whiteness`). ``quantization``: as
    :func:`prepare_joint`. ``subset``: as :func:`identify_prepared`.

    Raises:
        IdentificationError: as :func:`identify_joint`, for any of ``models``.

    """
    for model in models:  # refused before the samples are looked at
        chain_states(model)
    return identify_prepared(prepare_joint(stamps_ns, position, effort, name=name,
                                           quantization=quantization),
                             models, given=given, report=report, subset=subset)


@dataclass
class PreparedJoint:
    """One joint's usable samples and what its models share (:func:`prepare_joint`).

    ``still``: why the joint's noise cannot be identified ('' when it can). The dynamics
    fit (d and b) and the likelihood's profiles (their sums at every u searched) are kept
    as they are found: a caller that identifies the joint again (other models, or the
    whole stream after its subset) repeats no pass.
    """

    name: str
    stamps: ArrayLike  # as given to prepare_joint (its ``like`` compares them)
    stream: _Stream
    effort: Array | None
    dropped: int
    D: float | None
    still: str
    fitted: tuple[Dynamics | None, str] | None = None
    profiles: dict[tuple[int, bool], _Profile] = dataclasses.field(default_factory=dict)

    def profile(self, n: int, *, subset: bool) -> _Profile:
        """The profile of the chain of n states: the whole stream's, or its subset's."""
        key = (n, subset)
        if key not in self.profiles:
            stream = dataclasses.replace(self.stream, n=n)
            self.profiles[key] = _subset(stream) if subset else _Profile(stream)
        return self.profiles[key]

    def dynamics(self, *, moves: bool) -> tuple[Dynamics | None, str]:
        """D and b of the joint (fitted once, where it moves), or None and why not."""
        if not moves or self.effort is None:
            return _dynamics(self.stream, self.effort, moves=moves)
        if self.fitted is None:
            self.fitted = _dynamics(self.stream, self.effort, moves=moves)
        return self.fitted


def prepare_joint(stamps_ns: ArrayLike, position: ArrayLike, effort: ArrayLike | None = None,
                  *, name: str = '', quantization: float | str | None = FIND,
                  like: PreparedJoint | None = None) -> PreparedJoint:
    """The usable samples of one joint, its quantization step and whether it moves enough.

    ``quantization``: :func:`quantization_step` of the usable samples where the caller
    has it already (the samples as given, every one finite and after the one before),
    else FIND. ``like``: a joint prepared from the very same ``stamps_ns`` (the array
    object), every sample of it kept: its times are shared, not computed again (the
    joints of a stream whose messages all carry them).

    Raises:
        IdentificationError: as :func:`identify_joint` (the arrays' shapes and types).

    """
    total = int(np.asarray(position).size)
    shared = (like.stream if like is not None and like.stamps is stamps_ns
              and like.dropped == 0 and len(like.stream.y) == total else None)
    stream, u = _usable(stamps_ns, position, effort, like=shared)
    dropped = total - len(stream.y)
    if isinstance(quantization, str):
        D = quantization_step(stream.y) if len(stream.y) > 1 else None
    else:
        D = quantization
    distinct = len(np.unique(stream.y[:DISTINCT_PROBE]))  # enough where these have enough
    if distinct < MIN_DISTINCT:
        distinct = len(np.unique(stream.y))
    if len(stream.y) < MIN_SAMPLES:
        still = f'too few samples: {len(stream.y)} (need at least {MIN_SAMPLES})'
    elif distinct < MIN_DISTINCT:
        still = (f'the joint does not move: {distinct} distinct position(s) in '
                 f'{len(stream.y)} samples')
    else:
        still = ''
    return PreparedJoint(name, stamps_ns, stream, u, dropped, D, still)


def identify_prepared(joint: PreparedJoint, models: Sequence[type[JointModel]], *,
                      given: int | None = None, report: bool = True, subset: bool = False
                      ) -> tuple[JointTuning, ...]:
    """:func:`identify_joint_models` of a :func:`prepare_joint`'s joint.

    ``subset``: a stream of more than SUBSET_FROM samples is identified on its subset
    alone (:func:`_subset`: SUBSET_BLOCKS blocks, SUBSET_SAMPLES samples; q, sigma, their
    errors and ``log_likelihood`` all the subset's), e.g. to choose among models before
    the one kept is identified on the whole stream (whose search then starts from the
    subset's, its sums known).

    Raises:
        IdentificationError: a model is no chain of integrators without input, or
            ``given`` is below its chain's n.

    """
    return tuple(s.tuning(report=report)
                 for s in search_prepared(joint, models, given=given, subset=subset))


@dataclass(frozen=True)
class SearchedJoint:
    """A prepared joint's likelihood searched for one model: its optimum now, its tuning later.

    ``log_likelihood``: the tuning's (:func:`identify_prepared`'s ``given``), known from the
    search's sums; None for a joint that does not move (its tuning is its spread alone).
    :meth:`tuning` makes the rest of the tuning (its errors, the bounds of what the data
    cannot identify, the predicted std, the dynamics) from the same sums: the very
    tuning :func:`identify_prepared` gives, for a model a caller keeps, not for every
    model it compares.
    """

    joint: PreparedJoint
    model: type[JointModel]
    found: tuple[_Profile, float, float | None] | None  # (profile, u, at); None: still
    log_likelihood: float | None

    def tuning(self, *, report: bool = True) -> JointTuning:
        """The joint's tuning for the model (``report``: as :func:`identify_prepared`)."""
        joint = self.joint
        if self.found is None:
            return _still(joint.name, joint.stream, joint.dropped, joint.D, joint.still)
        profile, u, at = self.found
        return _identify(joint, profile, u, at, self.model, self.log_likelihood, report=report)


def search_prepared(joint: PreparedJoint, models: Sequence[type[JointModel]], *,
                    given: int | None = None, subset: bool = False
                    ) -> tuple[SearchedJoint, ...]:
    """Each model's search of a :func:`prepare_joint`'s joint (:class:`SearchedJoint`).

    ``given`` and ``subset`` as :func:`identify_prepared`, which is this, then each one's
    :meth:`SearchedJoint.tuning`.

    Raises:
        IdentificationError: as :func:`identify_prepared`.

    """
    ns = [chain_states(model) for model in models]
    if joint.still:
        return tuple(SearchedJoint(joint, model, None, None) for model in models)
    out = []
    for n, model in zip(ns, models, strict=True):
        profile = joint.profile(n, subset=False)
        if subset and profile.N > SUBSET_FROM:
            profile = joint.profile(n, subset=True)
        u_best, at = _optimum(profile, functools.partial(joint.profile, n, subset=True))
        out.append(SearchedJoint(joint, model, (profile, u_best, at),
                                 None if given is None
                                 else _profile_log_likelihood(profile, u_best, given)))
    return tuple(out)


def _identify(joint: PreparedJoint, profile: _Profile, u_best: float, at: float | None,
              model: type[JointModel], log_likelihood: float | None, *, report: bool
              ) -> JointTuning:
    """:func:`identify_joint` of a stream that moves: the report at the search's optimum."""
    stream, dropped, D, name = profile.stream, joint.dropped, joint.D, joint.name
    q, sigma2 = profile.estimates(u_best)
    sigma = math.sqrt(sigma2)
    # the errors where Newton's last differences are (a step from u_best), where it found u
    se_q, se_sigma = (_standard_errors(profile, u_best) if at is None
                      else _standard_errors(profile, at, NEWTON_H))
    separable, note = _separability_note(profile, u_best, se_q, se_sigma)
    moves = float(np.ptp(stream.y)) > MOVE_SPAN_SIGMAS * sigma
    q_used, sigma_used, used_note = _used_noise(profile, u_best, se_q, se_sigma, D)
    nu = _innovations_of(stream, q_used, sigma_used) if report else np.zeros(0)
    fit, dynamics_note = joint.dynamics(moves=moves)
    return JointTuning(
        name=name, samples=len(stream.y), dropped=dropped, rate=1.0 / stream.T, moves=moves,
        sigma=sigma, quantization=D,
        sigma_beyond_quantization=(None if D is None
                                   else math.sqrt(max(sigma2 - quantization_variance(D), 0.0))),
        q=q, se_log_q=se_q, se_log_sigma=se_sigma, separable=separable, note=note,
        damping=None if fit is None else fit.damping,
        gain=None if fit is None else fit.gain,
        se_damping=None if fit is None else fit.se_damping,
        se_gain=None if fit is None else fit.se_gain,
        dynamics_r2=None if fit is None else fit.r2, dynamics_note=dynamics_note,
        **_predicted(q_used, sigma_used, stream.T, model),
        whiteness=whiteness(nu) if len(nu) > 1 else None, model=model.name,
        q_used=q_used, sigma_used=sigma_used, used_note=used_note,
        log_likelihood=log_likelihood)


def _dynamics(stream: _Stream, u: Array | None, *, moves: bool
              ) -> tuple[Dynamics | None, str]:
    """Damping and gain (d, b) from the samples whose effort is finite, or None and why not."""
    finite = np.zeros(0, dtype=np.bool_) if u is None else np.isfinite(u)
    if u is None or not finite.any():
        return None, 'no effort in the bag' if u is None else 'no finite effort in the bag'
    if not moves:
        return None, 'the joint does not move enough'
    if finite.all():
        return identify_dynamics(stream.t, stream.y, u)
    return identify_dynamics(stream.t[finite], stream.y[finite], u[finite])


def _innovations_of(stream: _Stream, q: float, sigma: float) -> Array:
    """Normalized innovations of the kinematic filter over a usable stream."""
    e, s = filter_innovations(stream.dt, stream.y, q, sigma ** 2, stream.n)
    np.sqrt(s, out=s)
    return np.divide(e, s, out=e)


def _predicted(q: float, sigma: float, dt: float, model: type[JointModel]
               ) -> dict[str, float | None]:
    """predicted_velocity_std and predicted_acceleration_std of a JointTuning.

    None where the DARE has no solution (q or sigma 0), or the model has no such state.
    """
    none: dict[str, float | None] = {'predicted_velocity_std': None,
                                     'predicted_acceleration_std': None}
    if not (q > 0 and sigma > 0 and dt > 0):
        return none
    try:
        std = predicted_std(q, sigma, dt, model())  # type: ignore[call-arg]
    except (ValueError, ArithmeticError):
        return none
    return {'predicted_velocity_std': float(std[VELOCITY]),
            'predicted_acceleration_std': (float(std[ACCELERATION]) if len(std) > ACCELERATION
                                           else None)}


# -- held samples: a driver slower than its topic -------------------------------------------
#: a joint repeating at least this fraction of its readings exactly may be held
HELD_MIN_FRACTION = 0.3
#: ... and is, when its value changes by at least this many quantization steps (median)
HELD_MIN_STEPS = 2.0


@dataclass(frozen=True)
class Holding:
    """Whether a joint's readings are held samples (republished unchanged), and its figures.

    ``repeats``: the fraction of readings exactly equal to the one before; ``update_rate``
    (Hz): new values per second, the driver's true rate when held; ``run_length``: the mean
    samples a value lasts, ``run_cv`` their coefficient of variation (small: periodic);
    ``change_steps``: the median change of the value, in quantization steps (inf without a
    lattice).
    """

    repeats: float
    update_rate: float
    run_length: float
    run_cv: float
    change_steps: float
    held: bool
    reason: str


def detect_holding(stamps_ns: ArrayLike, position: ArrayLike,
                   quantization: float | None = None) -> Holding:
    """Tell held samples from a quantized encoder's repeats, on one joint's readings.

    A sensor with noise never repeats a reading exactly; a quantized encoder does, but only
    while the joint moves less than a step between samples, so its value then changes by
    one step (dither, a slow crawl). A held sample repeats the reading while the joint moves
    on: the value, when it changes, jumps by the motion of a whole update period, several
    steps (or, off any lattice, by the noise). So a joint is held when at least
    :data:`HELD_MIN_FRACTION` of its readings are exact repeats and its value changes by a
    median of at least :data:`HELD_MIN_STEPS` quantization steps (any change, without a
    lattice). Periodic run lengths (``run_cv`` small) are reported, not used: a quantized
    joint at a constant slow speed has them too.
    """
    t = np.asarray(stamps_ns, dtype=np.int64)
    y = np.asarray(position, dtype=np.float64)
    keep = np.isfinite(y)
    if not keep.all():
        t, y = t[keep], y[keep]
    del keep
    if len(y) < MIN_SAMPLES or t[-1] <= t[0]:
        return Holding(0.0, 0.0, 1.0, 0.0, 0.0, held=False, reason='too few samples')
    d = np.diff(y)
    repeat = d == 0
    fraction = float(np.mean(repeat))
    new_value = np.logical_not(repeat, out=repeat)
    changes = d[new_value]
    del d
    np.abs(changes, out=changes)
    rate = len(changes) / ((t[-1] - t[0]) / NS_PER_S)
    runs = np.diff(np.flatnonzero(np.concatenate([[True], new_value, [True]])))
    length = float(np.mean(runs))
    cv = float(np.std(runs) / length)
    steps = (math.inf if not changes.size or not quantization
             else float(np.median(changes, overwrite_input=True)) / quantization)
    figures = (fraction, rate, length, cv, steps)
    if not changes.size:
        return Holding(*figures, held=False, reason='the joint does not move')
    if fraction < HELD_MIN_FRACTION:
        return Holding(*figures, held=False, reason=f'{fraction:.0%} exact repeats')
    if steps < HELD_MIN_STEPS:
        return Holding(*figures, held=False,
                       reason=f'{fraction:.0%} exact repeats of a quantized encoder (its value '
                              f'changes by {steps:.2g} step(s))')
    jump = 'by the noise' if math.isinf(steps) else f'by {steps:.3g} steps'
    return Holding(*figures, held=True,
                   reason=f'held samples: {fraction:.0%} exact repeats, a new value every '
                          f'{length:.3g} samples ({rate:.3g} Hz), changing {jump}')
