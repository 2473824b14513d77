"""Linear joint models, their discretization, and the structural tests of the lesson.

Continuous model (lesson section 2)::

    x'(t) = A x(t) + B u(t),   y(t) = C x(t),   x = [q, q']  (rad, rad/s),  u in N m

Discrete model for a sample period dt (s)::

    x[k+1] = Ad x[k] + Bd u[k]

by forward Euler (``Ad = I + dt A``, ``Bd = dt B``, as the lesson's mini-lab does) or by
the exact zero-order hold (``[[Ad, Bd], [0, I]] = expm([[A, B], [0, 0]] dt)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from joint_observer.core import exact
from joint_observer.core.errors import ModelError

Matrix = NDArray[np.float64]
Discretization = Literal['zoh', 'euler']
DISCRETIZATIONS: tuple[Discretization, ...] = ('zoh', 'euler')


def as_matrix(value: ArrayLike, name: str, shape: tuple[int | None, int | None]) -> Matrix:
    """Return ``value`` as a finite 2-D float array of ``shape`` (None: any size).

    Raises:
        ModelError: naming ``name``, the expected and the found shape, or the non-finite entry.

    """
    try:
        array = np.array(value, dtype=np.float64, ndmin=2)
    except (TypeError, ValueError) as exc:
        msg = f'{name} must be a numeric matrix; found {value!r} ({exc})'
        raise ModelError(msg) from None
    # zip is strict: ndim is 2 here, as many sizes as shape has
    if array.ndim != 2 or any(e is not None and e != f
                              for e, f in zip(shape, array.shape, strict=True)):
        wanted = tuple('any' if e is None else e for e in shape)
        msg = f'Incompatible dimensions of {name}; expected {wanted} but found {array.shape}'
        raise ModelError(msg)
    if not np.all(np.isfinite(array)):
        msg = f'{name} must be finite; found {array.tolist()}'
        raise ModelError(msg)
    return array


@dataclass(frozen=True)
class LinearModel:
    """Continuous-time LTI model ``x' = A x + B u``, ``y = C x``.

    Attributes:
        A: state matrix, (n, n).
        B: input matrix, (n, m); for a joint, rad/s^2 per N m.
        C: output matrix, (p, n); for an encoder, ``[1, 0]``.

    """

    A: Matrix
    B: Matrix
    C: Matrix

    def __post_init__(self) -> None:
        """Check shapes: A square, B with A's rows, C with A's columns."""
        A = as_matrix(self.A, 'A', (None, None))
        n = A.shape[0]
        A = as_matrix(A, 'A', (n, n))
        object.__setattr__(self, 'A', A)
        object.__setattr__(self, 'B', as_matrix(self.B, 'B', (n, None)))
        object.__setattr__(self, 'C', as_matrix(self.C, 'C', (None, n)))

    @property
    def n_states(self) -> int:
        """Number of states n."""
        return int(self.A.shape[0])

    @property
    def n_inputs(self) -> int:
        """Number of inputs m."""
        return int(self.B.shape[1])

    @property
    def n_outputs(self) -> int:
        """Number of measured outputs p."""
        return int(self.C.shape[0])


@dataclass(frozen=True)
class DiscreteModel:
    """Discrete-time model ``x[k+1] = Ad x[k] + Bd u[k]``, ``y[k] = C x[k]`` at period dt (s)."""

    Ad: Matrix
    Bd: Matrix
    C: Matrix
    dt: float


def discretize(model: LinearModel, dt: float, method: Discretization = 'zoh') -> DiscreteModel:
    """Discretize ``model`` for a sample period ``dt`` (s) by ``'zoh'`` or ``'euler'``."""
    check_dt(dt)
    if method not in DISCRETIZATIONS:  # a caller without type checking may pass any string
        msg = f'discretization must be one of {DISCRETIZATIONS}; found {method!r}'
        raise ModelError(msg)
    n, m = model.n_states, model.n_inputs
    if method == 'euler':
        Ad = np.eye(n) + dt * model.A
        Bd = dt * model.B
    else:  # 'zoh', in the fixed-order arithmetic of exact: the same bits everywhere
        Ad_, Bd_ = exact.zoh(exact.mat(model.A), exact.mat(model.B), float(dt))
        Ad, Bd = exact.array(Ad_).reshape(n, n), exact.array(Bd_).reshape(n, m)
    return DiscreteModel(Ad=Ad, Bd=Bd, C=model.C, dt=float(dt))


def discretize_process_noise(A: Matrix, Q: Matrix, dt: float) -> Matrix:
    """Return ``Qd = int_0^dt expm(A s) Q expm(A s)' ds`` by Van Loan's method.

    ``Q`` is the continuous white-noise intensity acting on the states (for white
    acceleration noise of intensity q, ``Q = [[0, 0], [0, q]]`` in (rad/s^2)^2 s).

    Van Loan's block holds ``-A dt``: for a stiff joint at a long dt (damping 566 1/s at
    0.67 s) its exponential overflows. So it is taken over ``h = dt / 2^s`` with
    ``|A| h <= 1``, and doubled ``s`` times: ``Qd(2h) = Qd(h) + Ad(h) Qd(h) Ad(h)'``,
    ``Ad(2h) = Ad(h)^2``, every term bounded when A is stable or marginally so.
    """
    check_dt(dt)
    A_ = exact.mat(A)
    norm, halvings = exact.norm1(A_) * dt, 0
    while norm > 1.0:
        norm *= 0.5
        halvings += 1
    h = float(dt)
    for _ in range(halvings):
        h *= 0.5
    Phi, Qd_ = exact.van_loan(A_, exact.mat(Q), h)  # over h = dt / 2^s
    for _ in range(halvings):
        Qd_ = exact.add(Qd_, exact.matmul(exact.matmul(Phi, Qd_), exact.transpose(Phi)))
        Phi = exact.matmul(Phi, Phi)
    Qd = exact.array(exact.symmetric(Qd_))
    if not np.all(np.isfinite(Qd)):
        msg = (f'the process noise of the model does not discretize at dt = {dt:g} s: Qd is '
               'not finite (a model unstable over this dt)')
        raise ModelError(msg)
    return Qd


def check_dt(dt: float) -> None:
    """Refuse a sample period that is not finite and > 0."""
    if not (isinstance(dt, (int, float, np.floating)) and np.isfinite(dt) and dt > 0):
        msg = f'dt must be a finite number > 0 (s); found {dt!r}'
        raise ModelError(msg)


def observability_matrix(A: Matrix, C: Matrix) -> Matrix:
    """Return ``O = [C; C A; ...; C A^(n-1)]`` (lesson section 4)."""
    n = A.shape[0]
    rows = [C]
    for _ in range(n - 1):
        rows.append(rows[-1] @ A)
    return np.vstack(rows)


def controllability_matrix(A: Matrix, B: Matrix) -> Matrix:
    """Return ``[B, A B, ..., A^(n-1) B]``."""
    n = A.shape[0]
    cols = [B]
    for _ in range(n - 1):
        cols.append(A @ cols[-1])
    return np.hstack(cols)


def rank(M: Matrix) -> int:
    """Numerical rank by SVD with numpy's default tolerance."""
    return int(np.linalg.matrix_rank(M))


def is_observable(A: Matrix, C: Matrix) -> bool:
    """True if rank(O) = n: the state can be rebuilt from the output."""
    return rank(observability_matrix(A, C)) == int(A.shape[0])


def is_controllable(A: Matrix, B: Matrix) -> bool:
    """True if the controllability matrix has full rank n."""
    return rank(controllability_matrix(A, B)) == int(A.shape[0])


def unobservable_directions(A: Matrix, C: Matrix) -> Matrix:
    """Return an orthonormal basis (columns) of the null space of O: states y cannot see."""
    return np.asarray(scipy.linalg.null_space(observability_matrix(A, C)), dtype=np.float64)


def require_observable(A: Matrix, C: Matrix, name: str = 'model') -> None:
    """Raise ModelError with the unobservable direction if (A, C) is not observable."""
    null = unobservable_directions(A, C)
    if null.shape[1]:
        v = null[:, 0]
        v = v * np.sign(v[np.flatnonzero(np.abs(v) > 1e-12)[0]])  # first non-zero entry > 0
        direction = (np.round(v, 6) + 0.0).tolist()
        msg = (f'{name}: (A, C) is not observable: rank(O) = {A.shape[0] - null.shape[1]} '
               f'< n = {A.shape[0]}; the state direction {direction} gives no output')
        raise ModelError(msg)


def closed_loop_matrix(model: LinearModel, K: Matrix, L: Matrix) -> Matrix:
    """Return the observer-based feedback loop in (x, x_hat) coordinates.

    With ``u = -K x_hat`` and ``x_hat' = A x_hat + B u + L (y - C x_hat)``::

        [x'    ]   [ A      -B K          ] [x    ]
        [x_hat'] = [ L C    A - B K - L C ] [x_hat]

    The separation principle says its eigenvalues are those of A - B K and A - L C.
    """
    A, B, C = model.A, model.B, model.C
    K = as_matrix(K, 'K', (model.n_inputs, model.n_states))
    L = as_matrix(L, 'L', (model.n_states, model.n_outputs))
    return np.block([[A, -B @ K], [L @ C, A - B @ K - L @ C]])


def separation_error(model: LinearModel, K: Matrix, L: Matrix) -> float:
    """Largest distance between eig(closed loop) and eig(A - B K) with eig(A - L C).

    The two spectra are paired by a minimum-cost assignment, so the figure is the
    numerical departure from the separation principle (lesson section 5, Problem 5).
    """
    A, B, C = model.A, model.B, model.C
    full = np.linalg.eigvals(closed_loop_matrix(model, K, L))
    predicted = np.concatenate([np.linalg.eigvals(A - B @ K), np.linalg.eigvals(A - L @ C)])
    cost = np.abs(full[:, None] - predicted[None, :])
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].max())


def spectral_radius(M: Matrix) -> float:
    """Largest eigenvalue magnitude; a discrete recursion is stable when it is < 1."""
    return float(np.max(np.abs(np.linalg.eigvals(M))))
