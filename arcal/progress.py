"""Progress on stderr, on a terminal only: a self-overwriting line that is erased when the work is
done. On a pipe or a log nothing is printed, so that stderr carries only errors (one line each)."""

from __future__ import annotations

import sys

from arcal.errors import raise_if_signalled

__all__ = ["progress", "progress_done"]


def progress(msg: str, *, quiet: bool = False) -> None:
    """Show ``msg`` ("stage: detail") on a terminal. Long work calls this between its steps, so a
    received signal whose raise a library swallowed stops it here (:func:`arcal.errors.raise_if_signalled`)."""
    raise_if_signalled()
    if quiet or not msg or not sys.stderr.isatty():
        return
    print(f"\r{msg}\033[K", end="", file=sys.stderr, flush=True)


def progress_done(*, quiet: bool = False) -> None:
    if not quiet and sys.stderr.isatty():
        print("\r\033[K", end="", file=sys.stderr, flush=True)
