"""arcal's exception classes. All subclass :class:`ValueError`, so callers may catch either.

The command line turns any :class:`ArcalError` into one line on stderr and exit code 2
(``--debug`` shows the traceback). Anything else that escapes a command is a bug in arcal: it shows
its traceback and exits 1. Bad input is caught where it is read and raised as :class:`InputError`
naming the file (``source``) and the field.

:class:`ArcalWarning` is collected by the command line: it goes into the JSON's ``warnings`` with
``--json``, onto the one error line when the command fails, else one ``arcal: warning:`` line each
on stderr. Any other warning raised while a command runs (a library's, such as numpy's
floating-point RuntimeWarning) is a note about a computation, not about the input: the JSON's
``library_notes``, else an ``arcal: note:`` line with where it was raised; an error line leaves it off.
"""

from __future__ import annotations

__all__ = ["ArcalError", "ArcalValueError", "InputError", "UnitError", "DegenerateError", "ArcalWarning",
           "Interrupted", "note_signal", "received_signal", "raise_if_signalled", "forget_signals"]


class ArcalError(ValueError):
    """Base class of every error arcal raises on purpose."""


class ArcalValueError(ArcalError):
    """A value passed to a library function is out of its domain (names what it got)."""


class UnitError(ArcalError):
    """A quantity without a unit, with the wrong kind of unit, or with an implausible value."""


class InputError(ArcalError):
    """Bad input in a file or flag. ``source`` names the file (or flag), ``field`` the field."""

    def __init__(self, message: str, *, source: str | None = None, field: str | None = None):
        self.source = source
        self.field = field
        self.detail = message
        parts = [p for p in (source, field) if p]
        super().__init__(": ".join(parts + [message]))


class DegenerateError(ArcalError):
    """The geometry cannot determine the answer (coplanar points, parallel rays, ...)."""


def reason_of(exc: BaseException, name: str | None = None) -> str:
    """What ``exc`` says is wrong, without the location its message starts with: an
    :class:`InputError`'s ``detail``; any other error's message less a leading ``"name: "``, ``name``
    being what the caller passed as the value's name (:mod:`arcal.units` starts its messages so).
    For re-raising as an :class:`InputError` that names the location itself."""
    if isinstance(exc, (InputError, UnitError)) and getattr(exc, "detail", None) is not None:
        return exc.detail
    msg = str(exc)
    return msg[len(name) + 2:] if name and msg.startswith(f"{name}: ") else msg


class ArcalWarning(UserWarning):
    """Something the user should know about a result that is still given (provenance that does not
    match, a file from another arcal version, a degenerate but usable geometry)."""


# -- signals ------------------------------------------------------------------------------------------


class Interrupted(KeyboardInterrupt):
    """SIGINT, SIGTERM or SIGHUP (``signum``): unwinds like Ctrl-C, so temporary outputs are removed."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


_signalled: int | None = None  # the first signal the command line's handler received


def note_signal(signum: int) -> None:
    """Record a received signal (the command line's handler, before it raises :class:`Interrupted`)."""
    global _signalled
    if _signalled is None:
        _signalled = int(signum)


def forget_signals() -> None:
    """A new command starts: no signal received yet."""
    global _signalled
    _signalled = None


def received_signal() -> int | None:
    """The first signal received since the command started, or None."""
    return _signalled


def raise_if_signalled() -> None:
    """Raise :class:`Interrupted` if a signal was received since the command started. The handler
    raises at once, but a library call that catches every error can lose the raise (PyOpenGL's
    argument converters, run by ctypes, inside pyrender's catch-all handler); so each output's
    rename into place, the progress lines and the end of a command ask here: an interrupted command
    never publishes its output nor reports success."""
    if _signalled is not None:
        raise Interrupted(_signalled)
