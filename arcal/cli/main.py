"""The ``arcal`` command. Each subcommand group lives in its own module of :mod:`arcal.cli`.

Errors:

- bad input (:class:`~arcal.errors.ArcalError`, raised where a file or flag is read, naming it) and
  argparse's usage errors end the program with ONE line on stderr, ``arcal: error: ...``, exit 2;
- a file that cannot be read or written (``OSError``): one line naming the file, exit 2;
- anything else is a bug in arcal: its traceback, exit 1 (never relabelled as bad input);
- SIGINT, SIGTERM and SIGHUP unwind the command like Ctrl-C (temporary outputs removed, the old
  output kept): one line, exit 128 + the signal number;
- warnings raised while a command runs are collected: into the JSON's ``warnings`` with ``--json``,
  onto the error line when the command fails, else one ``arcal: warning:`` line each.

``--debug`` shows the traceback of any error.
"""

from __future__ import annotations

import argparse
import re
import signal
import sys

from arcal.cli.common import collecting_warnings, printable, take_warnings
from arcal.errors import ArcalError, Interrupted, forget_signals, note_signal, raise_if_signalled, received_signal

__all__ = ["main", "console_main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2)."""

    def error(self, message):  # noqa: D401 - argparse API
        where = self.prog.removeprefix("arcal").strip()
        hint = _spaced_value_hint(message) or _stray_hint(message)
        raise ArcalError(f"{where + ': ' if where else ''}{message}{hint}")


#: each command and the module of :mod:`arcal.cli` that registers it, in the order ``--help`` lists them
_COMMANDS = {"predict": "predict", "calibrate": "calibrate", "station": "calibrate", "evaluate": "evaluate",
             "noparallax": "psychophysics", "study": "psychophysics", "demo": "demo", "score": "demo",
             "bench": "bench", "gaze": "gaze", "export": "export", "sweep": "sweep"}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``arcal`` parser: every command, or with ``command`` (a name of :data:`_COMMANDS`) only
    the commands its module registers, which parse that command's arguments the same way; a command
    line names one command, and the other modules (and what they import) need not be loaded."""
    import importlib

    parser = _Parser(prog="arcal", description="Calibrate optical see-through AR headsets and score alignment.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    names = [_COMMANDS[command]] if command in _COMMANDS else list(dict.fromkeys(_COMMANDS.values()))
    for name in names:
        importlib.import_module(f"arcal.cli.{name}").register(sub)
    return parser


def _command_word(argv) -> str | None:
    """The command a command line names: its first word that is not an option of ``arcal`` itself
    (``--debug``; ``-h``, ``--version`` and anything else leave the whole parser to judge)."""
    for a in argv:
        if a == "--debug":
            continue
        return a if a in _COMMANDS else None
    return None


class _Version(argparse._VersionAction):
    """``--version``: arcal's version, read (from the installed metadata) only when asked."""

    def __call__(self, parser, namespace, values, option_string=None):
        from arcal.calfile import tool_version

        self.version = f"arcal {tool_version()}"
        super().__call__(parser, namespace, values, option_string)


def _add_version(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("--version", action=_Version, help="print arcal's version and exit")
    return parser


# -- argv pre-processing ------------------------------------------------------------------------------

#: the unit words arcal's flags take (arcal.units); ``--ipd 64 mm`` joins to ``--ipd=64mm``
_UNIT = re.compile(r"^(mm|cm|m|km|um|deg|arcmin|arcsec|rad|D|Hz|kHz|ms|s|px|dpi)$")
#: a value that is a number or a list of numbers, without its unit: ``64``, ``-0.1,0,-0.5``
_BARE = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?(,\s*[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?)*$")
#: a word after a bare value that is not a unit arcal knows: remembered for the error's hint
_STRAY: dict[str, tuple[str, str]] = {}
_PARSER: argparse.ArgumentParser | None = None


def _join_negative_values(argv):
    """``--fixation -0.1,0,-0.5m`` -> ``--fixation=-0.1,0,-0.5m``: argparse would take a value that
    starts with a minus sign and is not a plain number for an option."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a == "--":
            out.extend(argv[i:])
            break
        if a.startswith("--") and "=" not in a and i + 1 < len(argv) and re.match(r"^-[\d.]", argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def _join_spaced_units(argv):
    """``--ipd 64 mm`` and ``--ipd=64 mm`` -> ``--ipd=64mm``: a value and its unit written as two
    words read as one. A word after a bare value that is no unit is remembered, so that argparse's
    "unrecognized arguments" error can say how to write the flag."""
    _STRAY.clear()
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a == "--":
            out.extend(argv[i:])
            break
        if a.startswith("--") and "=" in a:
            flag, _, value = a.partition("=")
            if i + 1 < len(argv) and _BARE.match(value):
                nxt = argv[i + 1]
                if _UNIT.match(nxt):
                    out.append(f"{a}{nxt}")
                    i += 2
                    continue
                if re.match(r"^[^\W\d_]+$", nxt):
                    _STRAY[nxt] = (flag, value)
        elif a.startswith("--") and i + 2 < len(argv) and _BARE.match(argv[i + 1]):
            nxt = argv[i + 2]
            if _UNIT.match(nxt):
                out.append(f"{a}={argv[i + 1]}{nxt}")
                i += 3
                continue
            if re.match(r"^[^\W\d_]+$", nxt):
                _STRAY[nxt] = (a, argv[i + 1])
        out.append(a)
        i += 1
    return out


def _flag_default(flag: str):
    """The default of ``flag`` in any (sub)parser: an example of how its value is written."""

    def walk(p):
        for act in p._actions:
            if flag in act.option_strings and isinstance(act.default, str):
                return act.default
            if isinstance(act, argparse._SubParsersAction):
                for sp in act.choices.values():
                    r = walk(sp)
                    if r:
                        return r
        return None

    return walk(_PARSER) if _PARSER is not None else None


def _all_flags() -> list[str]:
    """Every long flag any (sub)parser takes."""
    out = set()

    def walk(p):
        for act in p._actions:
            out.update(o for o in act.option_strings if o.startswith("--"))
            if isinstance(act, argparse._SubParsersAction):
                for sp in act.choices.values():
                    walk(sp)

    if _PARSER is not None:
        walk(_PARSER)
    return sorted(out)


def _stray_hint(message: str) -> str:
    """For "unrecognized arguments": a mistyped flag's nearest flags, or, where the strays are
    existing files, that an unquoted glob was expanded by the shell."""
    import difflib
    import os

    if not message.startswith("unrecognized arguments"):
        return ""
    stray = message.split(":", 1)[-1].split()
    for word in stray:
        if word.startswith("--"):
            near = difflib.get_close_matches(word.split("=", 1)[0], _all_flags(), n=2, cutoff=0.75)
            if near:
                return f" (did you mean {' or '.join(near)}?)"
    if stray and all(os.path.exists(w) for w in stray):
        return (f" ({len(stray)} more file name(s): the shell expanded a glob; quote it, e.g. --images "
                "'DIR/*.jpg')")
    return ""


def _spaced_value_hint(message: str) -> str:
    if not message.startswith("unrecognized arguments"):
        return ""
    stray = message.split(":", 1)[-1].split()
    for word in stray:
        if word in _STRAY:
            flag, value = _STRAY[word]
            default = _flag_default(flag) or ""
            m = re.match(r"^\s*[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\s*([^\d\s]+)$", default.split(",")[-1])
            unit = m.group(1) if m else ""
            example = f"{value}{unit}" if unit else f"{value}<unit>"
            return (f" ({flag} {value} {word}: {word!r} is not a unit arcal knows; write the value and its unit as "
                    f"one word, e.g. {flag} {example}" + (f" (default {default})" if default else "") + ")")
    return ""


# -- signals ------------------------------------------------------------------------------------------


_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _on_signal(signum, frame):
    note_signal(signum)  # asked again before any output is published (the raise can be lost)
    for s in _SIGNALS:  # the unwinding (removing temporaries) runs to its end
        signal.signal(s, signal.SIG_IGN)
    raise Interrupted(signum)


def _exit_on_signal(signum, frame):
    """After the command's work (the ``arcal`` program's exit handlers, the interpreter's exit): a
    signal ends the process at once with 128 + its number. ``os._exit``, because a raise there lands
    in whatever finaliser runs, is only printed ("Exception ignored") and the status is 0, and
    SIGTERM's default would hide arcal's status (tests/hard_cases/test_io.py)."""
    import os

    os._exit(128 + int(signum))


def _set_signal_handlers(handlers: dict) -> dict:
    """Install ``handlers`` (signal -> handler; None: the default) where this is the main thread;
    the old ones."""
    old = {}
    for s, h in handlers.items():
        try:
            old[s] = signal.signal(s, signal.SIG_DFL if h is None else h)
        except (ValueError, OSError):  # not the main thread
            pass
    return old


#: the commands that render (pyrender through OpenGL): only these load OpenGL ahead of the command
_RENDERING = {("station", "simulate"), ("demo", None), ("score", None), ("bench", None)}
#: the commands that use OpenCV and mrcal (cheap to load, and loaded by the command anyway)
_NATIVE = {"calibrate", "station", "demo", "score", "bench"}


def _preload_native(command: str | None, what: str | None = None) -> None:
    """Import the native libraries a command will load before the signal handlers are installed:
    a C library may reset signal dispositions while it loads, and arcal's handlers must survive it.
    OpenGL only for the commands that render (:data:`_RENDERING`; camera, display and SPAAM
    calibration never touch it), through :func:`rendering.context.preload_gl`, which sets
    ``PYOPENGL_PLATFORM`` first."""
    import importlib

    if command not in _NATIVE:
        return
    for name in ("cv2", "mrcal"):
        try:
            importlib.import_module(name)
        except ImportError:
            pass  # the command itself says what is missing
    if (command, what if command == "station" else None) in _RENDERING:
        from rendering.context import preload_gl

        preload_gl()


# -- errors (the warnings are collected in arcal.cli.common) -----------------------------------------


def _strip_prefix(msg: str) -> str:
    return re.sub(r"^(arcal: (error: )?)+", "", msg)


def _error_line(msg: str) -> str:
    msg = _strip_prefix(" ".join(str(msg).split()))
    pending, _ = take_warnings()  # a library's notes are left off: the error says what went wrong
    if pending:
        msg += f" (warnings: {'; '.join(pending)})"
    return printable(f"arcal: error: {msg}")


def main(argv=None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); its exit status."""
    return _main(argv, exit_on_signal_after=False)


def _main(argv, *, exit_on_signal_after: bool) -> int:
    """:func:`main`; ``exit_on_signal_after``: once the command is done, a signal ends the process
    (:func:`_exit_on_signal`) instead of the signal handlers being given back."""
    global _PARSER
    argv = _join_spaced_units(_join_negative_values(list(sys.argv[1:] if argv is None else argv)))
    debug = "--debug" in argv
    forget_signals()
    old_handlers = _set_signal_handlers(dict.fromkeys(_SIGNALS, _on_signal))
    with collecting_warnings():
        try:
            return _run(argv, debug)
        finally:
            _set_signal_handlers(dict.fromkeys(old_handlers, _exit_on_signal) if exit_on_signal_after else old_handlers)
            _PARSER = None
            forget_signals()  # (a library call after main() in this process is not interrupted)


def _run(argv, debug: bool) -> int:
    global _PARSER
    try:
        _PARSER = _add_version(build_parser(_command_word(argv)))
        args = _PARSER.parse_args(argv)
        _preload_native(getattr(args, "command", None), getattr(args, "what", None))
        _set_signal_handlers(dict.fromkeys(_SIGNALS, _on_signal))  # again, after the native imports
        rc = int(args.func(args) or 0)
        raise_if_signalled()  # a signal whose raise a library swallowed: not a success
        own, notes = take_warnings()
        for w in notes:
            print(printable(f"arcal: note: {w}"), file=sys.stderr)
        for w in own:
            print(printable(f"arcal: warning: {w}"), file=sys.stderr)
        return rc
    except SystemExit as exc:  # --help, --version
        return exc.code if isinstance(exc.code, int) else 0
    except BrokenPipeError:  # e.g. `arcal ... --json | head`
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except ArcalError as exc:
        if debug:
            raise
        print(_error_line(str(exc)), file=sys.stderr)
        return 2
    except OSError as exc:
        # a file that cannot be read or written (a full disk, a permission, an I/O error): not a bug,
        # and not worth a traceback; named, one line
        if debug:
            raise
        names = [x for x in (getattr(exc, "filename", None), getattr(exc, "filename2", None)) if x]
        where = f"{names[0]}: " if names else ""
        print(_error_line(f"{where}{exc.strerror or exc}"), file=sys.stderr)
        return 2
    except Interrupted as exc:
        return _interrupted(exc.signum)
    except KeyboardInterrupt:
        print("arcal: interrupted; unfinished outputs removed", file=sys.stderr)
        return 130
    except Exception:  # noqa: BLE001 - a bug's traceback, unless a signal's raise became this error
        if received_signal() is None:
            raise
        return _interrupted(received_signal())


def _interrupted(signum: int) -> int:
    print(f"arcal: interrupted by {signal.Signals(signum).name}; unfinished outputs removed", file=sys.stderr)
    return 128 + int(signum)


def console_main() -> int:
    """The ``arcal`` program: :func:`main`, and after it a signal ends the process with 128 + its
    number (:func:`_exit_on_signal`). :func:`main` itself, as tests and scripts call it, gives the
    signal handlers back."""
    return _main(None, exit_on_signal_after=True)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(console_main())
