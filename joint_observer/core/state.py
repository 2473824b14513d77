"""The state layout: how many states a model has, their names, symbols and units.

Every joint model is a chain of derivatives of the joint position q, read by an encoder::

    x = [q, qdot, qddot, ...]    (rad, rad/s, rad/s^2, ...),    y = C x,  C = [1, 0, ...]

so column :data:`POSITION` of a state is q and column :data:`VELOCITY` is qdot, whatever
the number of states, and column :data:`ACCELERATION` qddot in a layout that has it
(:attr:`StateLayout.has_acceleration`). :func:`derivatives` is the one definition of those
names; a model holds its :class:`StateLayout`, and the estimators, the design functions,
the pipeline and the covariance output read the number of states and their names from it.
"""

from __future__ import annotations

from dataclasses import dataclass

from joint_observer.core.errors import ModelError

#: the column of q and of qdot in every layout
POSITION = 0
VELOCITY = 1
#: the column of qddot, in a layout of 3 states or more
ACCELERATION = 2

#: (name, symbol, unit) of q and its derivatives, in state order
_DERIVATIVES: tuple[tuple[str, str, str], ...] = (
    ('q', 'q', 'rad'),
    ('qdot', 'v', 'rad/s'),
    ('qddot', 'a', 'rad/s^2'),
    ('qdddot', 'j', 'rad/s^3'),
)


@dataclass(frozen=True)
class StateLayout:
    """The states of a model, in order.

    Attributes:
        names: one name per state (``'q'``, ``'qdot'``, ...).
        symbols: one short symbol per state, for the covariance fields (``P_qv``).
        units: one unit per state (``'rad'``, ``'rad/s'``, ...).

    """

    names: tuple[str, ...]
    symbols: tuple[str, ...]
    units: tuple[str, ...]

    def __post_init__(self) -> None:
        """Refuse a layout whose names, symbols and units differ in number, or repeat."""
        sizes = {len(self.names), len(self.symbols), len(self.units)}
        if len(sizes) != 1:
            msg = (f'a state layout needs one symbol and one unit per name; found '
                   f'{len(self.names)} names, {len(self.symbols)} symbols, '
                   f'{len(self.units)} units')
            raise ModelError(msg)
        if len(set(self.names)) != len(self.names) or len(set(self.symbols)) != len(self.symbols):
            msg = f'state names and symbols must be unique; found {self.names}, {self.symbols}'
            raise ModelError(msg)

    @property
    def n(self) -> int:
        """Number of states n."""
        return len(self.names)

    @property
    def has_acceleration(self) -> bool:
        """Whether the states hold qddot (column :data:`ACCELERATION`)."""
        return self.n > ACCELERATION

    def index(self, name: str) -> int:
        """The column of the state ``name``."""
        if name not in self.names:
            msg = f'no state {name!r} in the layout {list(self.names)}'
            raise ModelError(msg)
        return self.names.index(name)

    def covariance_entries(self) -> tuple[tuple[int, int], ...]:
        """The (row, column) of P's upper triangle, row by row: (0, 0), (0, 1), ..., (n-1, n-1)."""
        return tuple((i, j) for i in range(self.n) for j in range(i, self.n))

    def covariance_fields(self) -> tuple[str, ...]:
        """Names of :meth:`covariance_entries`: ``P_qq, P_qv, P_vv`` for [q, qdot]."""
        return tuple(f'P_{self.symbols[i]}{self.symbols[j]}'
                     for i, j in self.covariance_entries())


def derivatives(n: int) -> StateLayout:
    """The layout ``[q, qdot, ...]`` of n states: q and its first n - 1 derivatives.

    Beyond the third derivative the k-th is named ``q_d<k>``, symbol ``d<k>``, unit
    ``rad/s^<k>``.
    """
    if n < 1:
        msg = f'a layout of q and its derivatives needs at least 1 state; found {n}'
        raise ModelError(msg)
    rows = [_DERIVATIVES[k] if k < len(_DERIVATIVES) else (f'q_d{k}', f'd{k}', f'rad/s^{k}')
            for k in range(n)]
    names, symbols, units = zip(*rows, strict=True)
    return StateLayout(names, symbols, units)


#: the joint's [q, qdot] (the lesson's state)
POSITION_VELOCITY = derivatives(2)
