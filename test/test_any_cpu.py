"""Bit for bit on any machine: the bag regression under every CPU this one imitates.

The recorded bags (bags/) must replay to their recorded estimates, and the controller's law
give their recorded effort commands, bit for bit, on whatever machine replays them. The
floats of the estimate path are fixed-order basic arithmetic (joint_observer/core/exact.py),
so nothing a machine chooses may change them. Each variation below runs
test/any_cpu_child.py in its own process (every bag in one replay pass), which reports
what was in effect, and the test fails when a variation did not take effect:

- ``OPENBLAS_CORETYPE``: each OpenBLAS kernel this CPU can run (SkylakeX only with
  AVX-512; Zen, Haswell with AVX2; Sandybridge with AVX; Nehalem, Prescott always), the
  kernel checked in both numpy's and scipy's OpenBLAS;
- ``NPY_DISABLE_CPU_FEATURES``: numpy's dispatch cut to x86-64-v3 (no X86_V4, AVX512_ICL,
  AVX512_SPR), and to the x86-64-v2 baseline (no X86_V3 either), by the names of the numpy
  that runs (test/cpu_targets.py: numpy before 2.4 names AVX2, AVX512F, ...), checked in
  ``numpy.show_runtime()``;
- ``NUMBA_CPU_NAME=generic`` (no CPU-specific instructions in the kernels) and
  ``NUMBA_DISABLE_JIT=1`` (the kernels interpreted as Python).

Other Pythons need their own environment: scripts/any_cpu.sh runs the same child with each
installed Python (README, Developing).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cpu_targets
import pytest

REPO = Path(__file__).resolve().parent.parent
CHILD = REPO / 'test' / 'any_cpu_child.py'
NUMPY_V3 = ' '.join(cpu_targets.above_v3())
NUMPY_V2 = ' '.join(cpu_targets.above_v2())
TIMEOUT = 1800.0  # s: NUMBA_DISABLE_JIT interprets every kernel; a hang is not a pass


def cpu_flags() -> set[str]:
    try:
        text = Path('/proc/cpuinfo').read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith('flags'):
            return set(line.split(':', 1)[1].split())
    return set()


FLAGS = cpu_flags()
#: OpenBLAS kernels by the CPU flag each needs (x86-64; elsewhere no OPENBLAS variation)
KERNELS = [('SkylakeX', 'avx512f'), ('Zen', 'avx2'), ('Haswell', 'avx2'),
           ('Sandybridge', 'avx'), ('Nehalem', 'sse4_2'), ('Prescott', 'pni')]  # pni: SSE3
X86 = 'sse2' in FLAGS
VARIATIONS: list[tuple[str, dict[str, str]]] = [
    *[(f'openblas_{name}', {'OPENBLAS_CORETYPE': name}) for name, flag in KERNELS
      if flag in FLAGS],
    *([('numpy_no_x86_v4', {'NPY_DISABLE_CPU_FEATURES': NUMPY_V3}),
       ('numpy_x86_v2', {'NPY_DISABLE_CPU_FEATURES': NUMPY_V2})] if X86 else []),
    ('numba_generic', {'NUMBA_CPU_NAME': 'generic'}),
    ('numba_interpreted', {'NUMBA_DISABLE_JIT': '1'}),
]


def run_child(env: dict[str, str]) -> tuple[dict[str, object], subprocess.CompletedProcess[str]]:
    """Run the child under ``env`` added to this environment; (its VARIATION, the process)."""
    full = {**os.environ, **env}
    for name in ('OPENBLAS_CORETYPE', 'NPY_DISABLE_CPU_FEATURES', 'NUMBA_CPU_NAME',
                 'NUMBA_DISABLE_JIT'):
        if name not in env:
            full.pop(name, None)
    done = subprocess.run([sys.executable, str(CHILD)], env=full, capture_output=True,
                          text=True, timeout=TIMEOUT, check=False, cwd=REPO)
    line = next((x for x in done.stdout.splitlines() if x.startswith('VARIATION ')), None)
    assert line is not None, f'the child reported no variation:\n{done.stdout}\n{done.stderr}'
    return json.loads(line.removeprefix('VARIATION ')), done


def check_in_effect(env: dict[str, str], seen: dict[str, object],
                    default: dict[str, object]) -> None:
    """Fail unless the child ran with the variation ``env`` asked for."""
    if 'OPENBLAS_CORETYPE' in env:
        cores = seen['openblas']
        assert isinstance(cores, dict)
        assert set(cores) == {'numpy', 'scipy'}, f'OpenBLAS of numpy and scipy: {cores}'
        # a build runs the kernel asked for or the nearest it has (this one: Zen as
        # Haswell, Prescott as Katmai): for an older one than the default's, not the
        # default's
        asked = env['OPENBLAS_CORETYPE']
        defaults = default['openblas']
        assert isinstance(defaults, dict)
        for lib, core in cores.items():
            assert core == asked or core != defaults[lib] or asked in {'Zen', 'Haswell'}, (
                f'{lib} OpenBLAS runs {core}, not {asked}')
    if 'NPY_DISABLE_CPU_FEATURES' in env:
        simd = seen['simd']
        assert isinstance(simd, dict)
        off = env['NPY_DISABLE_CPU_FEATURES'].split()
        # each target cut is one numpy knows, and none of them is dispatched to
        assert set(off) <= set(simd['not_found']), f'numpy: {off} not all off in {simd}'
    numba = seen['numba']
    assert isinstance(numba, dict)
    if 'NUMBA_DISABLE_JIT' in env:
        assert numba['compiled'] is False, f'the kernels still compiled: {numba}'
    if 'NUMBA_CPU_NAME' in env:
        assert numba.get('cpu_name') == env['NUMBA_CPU_NAME'], f'numba: {numba}'


@pytest.fixture(scope='module')
def default() -> dict[str, object]:
    seen, done = run_child({})
    assert done.returncode == 0, f'the bags do not replay here as recorded:\n{done.stdout}'
    return seen


@pytest.mark.parametrize(('name', 'env'), VARIATIONS, ids=[v[0] for v in VARIATIONS])
def test_bags_replay_bit_for_bit_under(name, env, default):
    seen, done = run_child(env)
    check_in_effect(env, seen, default)
    assert done.returncode == 0, (
        f'{name} ({env}): the bags do not replay as recorded under {seen}:\n'
        f'{done.stdout[-6000:]}\n{done.stderr[-2000:]}')


def test_the_variations_cover_this_cpu():
    """Every OpenBLAS kernel this CPU can run, both numpy cuts, both numba ones."""
    names = {v[0] for v in VARIATIONS}
    assert {'numba_generic', 'numba_interpreted'} <= names
    if 'avx2' in FLAGS:
        assert {'openblas_Haswell', 'openblas_Zen', 'openblas_Sandybridge',
                'openblas_Nehalem', 'numpy_no_x86_v4', 'numpy_x86_v2'} <= names
    assert ('openblas_SkylakeX' in names) == ('avx512f' in FLAGS)
