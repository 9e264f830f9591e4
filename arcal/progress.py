"""Progress on stderr. On a terminal: a self-overwriting line that is erased when the work is done.
Off a terminal (a pipe, CI, a station's log): plain lines ``arcal: stage: detail``, once the work
has run :data:`PLAIN_AFTER_S` seconds, then at each new stage and at least every
:data:`PLAIN_EVERY_S` seconds within one; quick commands and early errors stay one line.
``ARCAL_PROGRESS=off`` silences both (``on``: plain lines from the start)."""

from __future__ import annotations

import os
import sys
import time

from arcal.errors import raise_if_signalled

__all__ = ["progress", "progress_done", "PLAIN_AFTER_S", "PLAIN_EVERY_S"]

#: plain lines start once the work has run this long
PLAIN_AFTER_S = 3.0
#: and repeat within a stage at most this often
PLAIN_EVERY_S = 5.0

_state = {"t0": None, "last_t": None, "stage": None}


def _mode() -> str:
    m = os.environ.get("ARCAL_PROGRESS", "auto").strip().lower()
    return m if m in ("auto", "off", "on") else "auto"


def progress(msg: str, *, quiet: bool = False) -> None:
    """Show ``msg`` ("stage: detail"). Long work calls this between its steps, so a received signal
    whose raise a library swallowed stops it here (:func:`arcal.errors.raise_if_signalled`)."""
    raise_if_signalled()
    mode = _mode()
    if quiet or not msg or mode == "off":
        return
    msg = msg.encode("utf-8", "surrogateescape").decode("utf-8", "replace")  # a non-UTF-8 path's bytes
    if sys.stderr.isatty() and mode == "auto":
        print(f"\r{msg}\033[K", end="", file=sys.stderr, flush=True)
        return
    now = time.monotonic()
    if _state["t0"] is None:
        _state["t0"] = now
    stage = msg.split(":", 1)[0]
    if mode == "auto" and now - _state["t0"] < PLAIN_AFTER_S:
        return
    last = _state["last_t"]
    if stage != _state["stage"] or last is None or now - last >= PLAIN_EVERY_S:
        print(f"arcal: {msg}", file=sys.stderr, flush=True)
        _state["last_t"], _state["stage"] = now, stage


def progress_done(*, quiet: bool = False) -> None:
    if not quiet and _mode() == "auto" and sys.stderr.isatty():
        print("\r\033[K", end="", file=sys.stderr, flush=True)
