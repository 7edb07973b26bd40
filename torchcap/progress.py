"""Progress bars on stderr, shown only where a person watches a terminal.

Commands make their bars with :func:`bar`; lines they print on stdout while a bar runs go through :func:`echo`,
so the bar is cleared and redrawn around them (stdout stays exactly the command's table). Long work inside the
library (the mesh dummy's first-use lattice build) shows a bar only when the command line has switched
:data:`library_bars` on with :func:`show_library_bars`: library users are not spammed.
"""

from __future__ import annotations

import sys
from contextlib import contextmanager

from tqdm import tqdm

#: Whether library code (not the commands) shows its bars; the ``torchcap`` command sets it unless ``--quiet``.
library_bars = False


def _terminal() -> bool:
    """Is stderr a terminal (where a bar is read, not logged)?"""
    return sys.stderr.isatty()


def bar(total: int, desc: str, enabled: bool = True, unit: str = "frame", leave: bool = False) -> tqdm:
    """A tqdm bar on stderr with a total and a time estimate; disabled unless ``enabled`` and stderr is a terminal
    (``leave``: keep the finished bar on screen)."""
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=not (enabled and _terminal()),
                leave=leave, dynamic_ncols=True)


def library_bar(total: int, desc: str, unit: str = "it") -> tqdm:
    """A bar for long work inside the library: shown only when :data:`library_bars` is on (see :func:`bar`)."""
    return bar(total, desc, library_bars, unit)


@contextmanager
def show_library_bars(enabled: bool):
    """Switch :data:`library_bars` for the duration of a command."""
    global library_bars
    before, library_bars = library_bars, enabled
    try:
        yield
    finally:
        library_bars = before


def echo(text: str) -> None:
    """Print a line on stdout (flushed) without tearing a bar on stderr."""
    with tqdm.external_write_mode(file=sys.stdout):
        print(text, flush=True)
