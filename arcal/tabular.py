"""Reading the small CSV and TOML files users give: validated at the boundary.

Errors name the file, the field (column or key) and the row, in one line
(:class:`~arcal.errors.InputError`).
"""

from __future__ import annotations

import csv
import math
import re
import tomllib
from pathlib import Path

from arcal.errors import InputError

__all__ = ["read_csv", "read_toml", "read_text", "require_file", "MAX_TEXT_BYTES"]

#: Text inputs larger than this are refused before reading (a station's files are kilobytes).
MAX_TEXT_BYTES = 64 * 1024 * 1024


def require_file(path, *, field: str | None = None) -> Path:
    from arcal.io import require_input_file  # regular files only (devices and FIFOs refused)

    return require_input_file(path, field=field, max_bytes=MAX_TEXT_BYTES)


def read_text(p: Path) -> str:
    """A text file as UTF-8, with one-line errors naming it."""
    from arcal.io import read_input_text  # bounded while reading, not from st_size

    return read_input_text(p, max_bytes=MAX_TEXT_BYTES)


def read_csv(path, columns: dict, *, optional: dict | None = None, min_rows: int = 1) -> list[dict]:
    """Rows of a CSV with a header, each converted and checked.

    Parameters
    ----------
    columns : dict name -> type
        Required columns. A type is ``float`` (finite), ``int`` (integer-valued, >= 0), ``str``
        (non-empty), or a tuple of allowed strings.
    optional : dict name -> type
        Columns that may be absent (or empty in a row: the value is then ``None``).
    """
    p = require_file(path)
    text = read_text(p)
    from arcal.io import csv_lines, csv_rows  # bounded lines, fields and rows

    reader = csv.DictReader(csv_lines(text, p))
    header = [h.strip() for h in (reader.fieldnames or [])]
    if not header:
        raise InputError("empty file; expected a header line with " + ",".join(columns), source=str(p))
    reader.fieldnames = header
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise InputError(f"the header names column {dup[0]!r} more than once: which one is meant cannot be told",
                         source=str(p), field=dup[0])
    missing = [c for c in columns if c not in header]
    if missing:
        raise InputError(
            f"missing column(s) {', '.join(missing)}; expected header {','.join(columns)} (got {','.join(header)})",
            source=str(p),
            field=missing[0],
        )
    optional = optional or {}
    rows = []
    for i, raw in enumerate(csv_rows(reader, p), start=2):
        if raw is None or all((v is None or str(v).strip() == "") for v in raw.values()):
            continue
        if None in raw:  # more fields than the header
            raise InputError(f"line {i} has more fields than the header", source=str(p))
        rec = {}
        for name, typ in list(columns.items()) + [(k, v) for k, v in optional.items() if k in header]:
            val = raw.get(name)
            val = "" if val is None else str(val).strip()
            if val == "" and name in optional:
                rec[name] = None
                continue
            rec[name] = _convert(val, typ, p, name, i)
        rows.append(rec)
    if len(rows) < min_rows:
        raise InputError(f"needs at least {min_rows} data row(s), found {len(rows)}", source=str(p))
    return rows


#: A number as a file writes one: ASCII digits, optional sign, point and exponent (Python's float()
#: would also take "6_40", other scripts' digits, "nan" and "infinity").
_NUMBER = re.compile(r"^[ \t]*[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?[ \t]*$", re.ASCII)


def _convert(val: str, typ, p: Path, name: str, line: int):
    where = f"{name} (line {line})"
    if typ in (float, int) and not _NUMBER.match(val):
        what = "a number" if typ is float else "a count"
        raise InputError(f"{val!r} is not {what} (digits 0-9, a point, an exponent)", source=str(p), field=where)
    if typ is float:
        try:
            x = float(val)
        except ValueError:
            raise InputError(f"{val!r} is not a number", source=str(p), field=where) from None
        if not math.isfinite(x):
            raise InputError(f"{val!r} is not finite", source=str(p), field=where)
        return x
    if typ is int:
        try:
            x = float(val)
        except ValueError:
            raise InputError(f"{val!r} is not a count", source=str(p), field=where) from None
        if not math.isfinite(x) or x != int(x) or x < 0:
            raise InputError(f"{val!r} is not a non-negative whole number", source=str(p), field=where)
        return int(x)
    if typ is str:
        if not val:
            raise InputError("empty", source=str(p), field=where)
        return val
    if isinstance(typ, tuple):
        if val not in typ:
            raise InputError(f"{val!r} is not one of {', '.join(typ)}", source=str(p), field=where)
        return val
    raise TypeError(f"unknown column type {typ!r}")


def read_toml(path, *, field: str | None = None) -> dict:
    p = require_file(path, field=field)
    try:
        return tomllib.loads(read_text(p))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML: {exc}", source=str(p)) from None
