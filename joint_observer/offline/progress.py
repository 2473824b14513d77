"""The progress line a long offline command prints on stderr (replay, tune, smooth)."""

from __future__ import annotations

import sys


def print_progress(done: int, total: int, *, label: str = 'replay', unit: str = 'messages'
                   ) -> None:
    """A progress line on stderr, redrawn in place on a terminal."""
    if sys.stderr.isatty():
        sys.stderr.write(f'\r{label} {done}/{total} {unit} ({100 * done / max(total, 1):.0f}%)')
        sys.stderr.flush()


def end_progress() -> None:
    """End the line :func:`print_progress` redraws, on a terminal."""
    if sys.stderr.isatty():
        sys.stderr.write('\n')
