"""One variation of test_any_cpu.py: what is in effect, then the bag regression under it.

Run as ``python test/any_cpu_child.py [pytest args]`` with the variation in the environment
(OPENBLAS_CORETYPE, NPY_DISABLE_CPU_FEATURES, NUMBA_CPU_NAME, NUMBA_DISABLE_JIT, another
Python). It prints one line ``VARIATION {json}``: the kernels OpenBLAS runs (numpy's and
scipy's own copies, asked by ctypes), numpy's SIMD targets as ``numpy.show_runtime()``
reports them, numba's JIT and CPU, the Python; then runs, in this process,
test/test_bag_regression.py's bit-for-bit tests: the replay of every scenario bag against
its recorded estimates and the controller's law against its recorded effort commands.
The exit code is pytest's; it stops at the first failure (``-x``).
"""

from __future__ import annotations

import ast
import contextlib
import ctypes
import io
import json
import re
import sys
from pathlib import Path

TESTS = ['test_replay_reproduces_the_recorded_estimates_bit_for_bit',
         'test_controller_law_reproduces_the_recorded_effort_commands']


def openblas_cores() -> dict[str, str]:
    """The kernel each OpenBLAS library loaded by numpy and scipy runs ('numpy': 'Haswell')."""
    import numpy as np
    import scipy
    import scipy.linalg

    del scipy.linalg  # imported for its OpenBLAS
    cores = {}
    for module in (np, scipy):
        libs = Path(module.__file__).parent.parent / f'{module.__name__}.libs'
        for path in sorted(libs.glob('*openblas*')):
            lib = ctypes.CDLL(str(path))
            for name in ('scipy_openblas_get_corename64_', 'scipy_openblas_get_corename',
                         'openblas_get_corename64_', 'openblas_get_corename'):
                function = getattr(lib, name, None)
                if function is not None:
                    function.restype = ctypes.c_char_p
                    cores[module.__name__] = function().decode()
                    break
    return cores


def simd_targets() -> dict[str, list[str]]:
    """numpy.show_runtime()'s 'simd_extensions': baseline, found, not_found."""
    import numpy as np

    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        np.show_runtime()
    found = re.search(r"\{'simd_extensions': (\{.*?\})\}", out.getvalue(), re.DOTALL)
    if found is None:
        msg = f'numpy.show_runtime() printed no simd_extensions:\n{out.getvalue()}'
        raise RuntimeError(msg)
    targets: dict[str, list[str]] = ast.literal_eval(found.group(1))
    return targets


def numba_state() -> dict[str, object]:
    """Numba's JIT (the package's kernels compiled or interpreted) and its target CPU."""
    from joint_observer.core.compiled import COMPILED

    state: dict[str, object] = {'compiled': COMPILED}
    with contextlib.suppress(ImportError):
        import numba

        state['cpu_name'] = numba.config.CPU_NAME
    return state


def main(argv: list[str]) -> int:
    import pytest

    variation = {'python': sys.version.split()[0], 'openblas': openblas_cores(),
                 'simd': simd_targets(), 'numba': numba_state()}
    print('VARIATION ' + json.dumps(variation), flush=True)  # noqa: T201
    here = Path(__file__).resolve().parent
    return int(pytest.main([str(here / 'test_bag_regression.py'), '-k', ' or '.join(TESTS),
                            '-p', 'no:cacheprovider', '-q', '-x', *argv]))


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
