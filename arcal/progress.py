"""Progress on stderr: a live line on a terminal; on a pipe or log, one line per stage."""

from __future__ import annotations

import sys

__all__ = ["progress", "progress_done"]

_last_stage: list[str] = [""]


def progress(msg: str, *, quiet: bool = False) -> None:
    """Show ``msg`` ("stage: detail"). Terminals get a self-overwriting line."""
    if quiet or not msg:
        return
    err = sys.stderr
    if err.isatty():
        print(f"\r{msg}\033[K", end="", file=err, flush=True)
        return
    stage = msg.rsplit(" ", 1)[0]
    if stage != _last_stage[0]:
        _last_stage[0] = stage
        print(msg, file=err, flush=True)


def progress_done(*, quiet: bool = False) -> None:
    if not quiet and sys.stderr.isatty():
        print("\r\033[K", end="", file=sys.stderr, flush=True)
    _last_stage[0] = ""
