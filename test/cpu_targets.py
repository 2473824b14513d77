"""numpy's SIMD dispatch targets by the names this numpy knows, for tests that imitate a CPU.

numpy 2.4 names its x86-64 targets by level: X86_V2 (the baseline), X86_V3, X86_V4,
AVX512_ICL, AVX512_SPR. Older numpy (2.2 on Python 3.10) names them by feature: SSSE3 ... SSE42
(dispatched there, the baseline being SSE3), AVX, F16C, FMA3, AVX2, then AVX512F, AVX512_SKX
and others. ``NPY_DISABLE_CPU_FEATURES`` ignores a name it does not know without a word, so a
test cuts the targets by the names of the numpy it runs, read here from numpy itself.
"""

from __future__ import annotations

from numpy._core._multiarray_umath import __cpu_dispatch__ as DISPATCH  # noqa: N812

#: numpy 2.4 or newer: its targets are named by x86-64 level
LEVEL_NAMES = 'X86_V3' in DISPATCH
#: the x86-64-v3 features older numpy dispatches to by name
_V3_FEATURES = ('AVX', 'F16C', 'FMA3', 'AVX2')


def above_v3() -> list[str]:
    """The targets above x86-64-v3 (AVX-512 and newer), by this numpy's names."""
    if LEVEL_NAMES:
        return [t for t in ('X86_V4', 'AVX512_ICL', 'AVX512_SPR') if t in DISPATCH]
    return [t for t in DISPATCH if t.startswith('AVX512')]


def above_v2() -> list[str]:
    """The targets above x86-64-v2 (x86-64-v3 and up), by this numpy's names."""
    if LEVEL_NAMES:
        return ['X86_V3', *above_v3()]
    return [*[t for t in _V3_FEATURES if t in DISPATCH], *above_v3()]
