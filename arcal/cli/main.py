"""The ``arcal`` command. Each subcommand group lives in its own module of :mod:`arcal.cli`.

Any :class:`~arcal.errors.ArcalError` (and argparse's own usage errors) ends the program with one
line on stderr and exit code 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import sys

from arcal.errors import ArcalError

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2)."""

    def error(self, message):  # noqa: D401 - argparse API
        raise ArcalError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    from arcal.cli import bench, calibrate, demo, predict, psychophysics

    parser = _Parser(prog="arcal", description="Calibrate optical see-through AR headsets and score alignment.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for module in (predict, calibrate, psychophysics, demo, bench):
        module.register(sub)
    return parser


def _join_negative_values(argv):
    """``--fixation -0.1,0,-0.5m`` -> ``--fixation=-0.1,0,-0.5m``: argparse would take a value that
    starts with a minus sign and is not a plain number for an option."""
    import re

    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a.startswith("--") and "=" not in a and i + 1 < len(argv) and re.match(r"^-[\d.]", argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv=None) -> int:
    argv = _join_negative_values(list(sys.argv[1:] if argv is None else argv))
    debug = "--debug" in argv
    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args) or 0)
    except BrokenPipeError:  # e.g. `arcal ... --json | head`
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except ArcalError as exc:
        if debug:
            raise
        msg = str(exc).replace("\n", " ")
        print(f"arcal: error: {msg}", file=sys.stderr)
        return 2
    except (OSError, ValueError, KeyError, TypeError, IndexError, ArithmeticError, RuntimeError) as exc:
        # Input that slipped past the checks at the boundary (a malformed file deep in a library,
        # a full disk): still one line and exit code 2, never a traceback, unless --debug.
        if debug:
            raise
        where = f" ({exc.filename})" if isinstance(exc, OSError) and getattr(exc, "filename", None) else ""
        msg = (str(exc).strip().splitlines() or [""])[0]
        print(f"arcal: error: {type(exc).__name__}{where}: {msg} (--debug shows the traceback)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("arcal: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
