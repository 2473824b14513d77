"""The core's hot loops compiled by numba where it is installed, run as Python where not.

A loop is written once, as a plain Python function over numpy arrays and floats, and
decorated with :func:`njit`: with numba it is compiled on its first call (and cached on
disk, ``cache=True``); without numba, or with ``NUMBA_DISABLE_JIT=1``, the very same
function runs in the interpreter, about a hundred times slower and with the same results.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any, TypeVar, cast, overload

F = TypeVar('F', bound=Callable[..., Any])


def _numba() -> Any:  # noqa: ANN401 - the numba module, untyped
    """The numba module, or None where it is not installed."""
    try:
        return importlib.import_module('numba')
    except ImportError:
        return None


_NUMBA = _numba()
#: True when the decorated loops run compiled (numba installed and its JIT not disabled)
COMPILED: bool = _NUMBA is not None and not bool(_NUMBA.config.DISABLE_JIT)


@overload
def njit(fn: F) -> F: ...
@overload
def njit(fn: None = None, **options: Any) -> Callable[[F], F]: ...  # noqa: ANN401 - numba's
def njit(fn: F | None = None, **options: Any) -> F | Callable[[F], F]:
    """``numba.njit(cache=True, **options)(fn)`` when numba imports, else ``fn`` itself.

    ``@njit`` or ``@njit(inline='always')`` (a function inlined into its compiled callers).
    """
    def decorate(f: F) -> F:
        if _NUMBA is None:
            return f
        return cast('F', _NUMBA.njit(cache=True, **options)(f))
    return decorate if fn is None else decorate(fn)
