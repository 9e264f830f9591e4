"""Safe file input and output.

Input: every text, JSON and CSV file is opened by :func:`open_input` and read by
:func:`read_input_bytes` (:func:`read_input_text`): only a regular file (a device, a FIFO or a socket
is refused; opened non-blocking, so a FIFO swapped in cannot hang it), its size bounded while it is
read, never trusted from ``st_size`` (``/proc`` files report 0). CSV lines, fields and rows are
bounded (:func:`csv_lines`, :func:`csv_rows`).

Output: atomic writes. A file is written as ``.NAME.partial-PID`` beside the target, fsynced and
renamed into place (``os.replace``); a folder is built as ``.NAME.partial-PID`` and renamed into
place (an existing one first renamed aside to ``.NAME.old-PID``, removed after), so a killed or
interrupted command leaves the old output as it was. Only a regular file, or a folder arcal wrote
(it holds :data:`OUTPUT_MARKER`), is replaced, and only with ``force``; a device, a symlink, ``.``,
``..`` and the empty path are refused. Every writer holds an exclusive lock (:mod:`filelock`,
``.NAME.lock`` beside the target, removed when done), so a concurrent writer is refused; under it,
what killed runs left in that folder is removed first (an old output a kill left set aside, with
nothing in its place, is put back).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import stat
from pathlib import Path

from arcal.errors import InputError, raise_if_signalled
from arcal.limits import MAX_CSV_FIELD_BYTES, MAX_CSV_ROWS, MAX_INPUT_BYTES

__all__ = ["require_input_file", "open_input", "read_input_bytes", "read_input_text", "csv_lines", "csv_rows",
           "atomic_write_bytes", "atomic_write_text", "atomic_write_json", "atomic_output_dir", "check_can_write",
           "final_path", "current_path", "to_jsonable", "OUTPUT_MARKER"]

#: A file inside every folder arcal writes; only such a folder is replaced with ``--force``.
OUTPUT_MARKER = ".arcal-output"
#: what a write leaves beside its target while it runs: ``.NAME.partial-PID`` (the new output) and
#: ``.NAME.old-PID`` (an old folder set aside for a moment)
_LEFTOVER = re.compile(r"\.(.+)\.(partial|old)-(\d+)")

#: an output name longer than this is carried by its hash in the names beside it (the lock, the
#: temporary): ``.NAME.partial-PID`` must itself fit the file system's 255 bytes
_AUX_NAME_MAX = 200
#: long output names whose temporaries this process is building, by the short name they carry
_LONG_NAMES: dict[str, str] = {}


def aux_name(name: str) -> str:
    """What the lock and the temporaries beside output ``name`` carry in place of it: ``name`` itself,
    or ``~`` and a hash of it for a name too long to be extended by ``.NAME.partial-PID``."""
    if len(os.fsencode(name)) <= _AUX_NAME_MAX:
        return name
    import hashlib

    return "~" + hashlib.sha256(os.fsencode(name)).hexdigest()[:24]

# -- input ------------------------------------------------------------------------------------------


def _kind(mode: int) -> str:
    for test, what in ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISLNK, "a symbolic link")):
        if test(mode):
            return what
    return "not a regular file"


def _mib(n: int) -> str:
    return f"{n // (1024 * 1024)} MiB" if n >= 1024 * 1024 else f"{n} bytes"


def _file_inside(folder: Path, field: str | None) -> str:
    """A hint for a folder given where a file is expected: the file in it that the flag names
    (``--calibration`` -> ``calibration.json``; any ``.cameramodel`` for ``--camera``)."""
    if not field or not field.startswith("--"):
        return ""
    try:
        found = sorted(folder.glob(f"{field[2:]}.*"))
        if field == "--camera":
            found += sorted(f for f in folder.glob("*.cameramodel") if f not in found)
    except OSError:
        return ""
    found = [f for f in found if f.is_file()]
    if len(found) == 1:
        return f"; did you mean {found[0]}?"
    if found:
        return f"; it holds {', '.join(f.name for f in found[:4])}: name one"
    return ""


def require_input_file(path, *, field: str | None = None, max_bytes: int = MAX_INPUT_BYTES) -> Path:
    """``path`` as a :class:`Path` if it names an existing regular file (symlinks followed) of at most
    ``max_bytes``; else :class:`InputError`. Devices and FIFOs are refused without opening them."""
    s = os.fspath(path)
    if s == "":
        raise InputError("empty path", field=field)
    p = Path(s)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise InputError("no such file", source=str(p), field=field) from None
    except PermissionError:
        raise InputError("permission denied", source=str(p), field=field) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", source=str(p), field=field) from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError("is a folder, expected a file" + _file_inside(p, field), source=str(p), field=field)
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"is {_kind(st.st_mode)}, not a regular file", source=str(p), field=field)
    if st.st_size > max_bytes:
        raise InputError(f"file larger than {_mib(max_bytes)}", source=str(p), field=field)
    return p


def open_input(path, *, field: str | None = None, max_bytes: int = MAX_INPUT_BYTES):
    """A regular file of at most ``max_bytes``, open for reading (binary): the one opening of every
    input file. Non-blocking (a FIFO swapped in after the check cannot hang the open) and checked
    again on the open descriptor. :func:`read_input_bytes` reads it bounded; a reader that memory-maps
    a large file maps this descriptor (its size checked here)."""
    p = require_input_file(path, field=field, max_bytes=max_bytes)
    try:
        f = open(os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC), "rb")
    except PermissionError:
        raise InputError("permission denied", source=str(p), field=field) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", source=str(p), field=field) from None
    st = os.fstat(f.fileno())
    if not stat.S_ISREG(st.st_mode) or st.st_size > max_bytes:
        f.close()
        raise InputError(f"is {_kind(st.st_mode)}, not a regular file" if not stat.S_ISREG(st.st_mode)
                         else f"file larger than {_mib(max_bytes)}", source=str(p), field=field)
    return f


def read_input_bytes(path, *, field: str | None = None, max_bytes: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of a regular file (:func:`open_input`), reading at most ``max_bytes`` + 1: a longer
    file is refused whatever its ``st_size`` says (``/proc`` files say 0)."""
    with open_input(path, field=field, max_bytes=max_bytes) as f:
        try:
            data = f.read(max_bytes + 1)
        except OSError as exc:
            raise InputError(f"cannot read: {exc.strerror}", source=os.fspath(path), field=field) from None
    if len(data) > max_bytes:
        raise InputError(f"file larger than {_mib(max_bytes)}", source=os.fspath(path), field=field)
    return data


def read_input_text(path, *, field: str | None = None, max_bytes: int = MAX_INPUT_BYTES) -> str:
    """A regular file's text as UTF-8 (a leading BOM dropped), bounded as :func:`read_input_bytes`."""
    data = read_input_bytes(path, field=field, max_bytes=max_bytes)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError("not a UTF-8 text file", source=os.fspath(path), field=field) from None


def csv_lines(text: str, source, *, max_rows: int = MAX_CSV_ROWS, max_line: int = 16 * MAX_CSV_FIELD_BYTES):
    """The lines of a CSV text, refused (naming the file and line) when there are more than
    ``max_rows`` + 1 or one is longer than ``max_line`` characters: bounded before ``csv`` parses."""
    lines = text.splitlines()
    if len(lines) > max_rows + 1:
        raise InputError(f"{len(lines) - 1} rows; at most {max_rows}", source=str(source))
    for i, line in enumerate(lines, start=1):
        if len(line) > max_line:
            raise InputError(f"a line of {len(line)} characters (at most {max_line})", source=str(source),
                             field=f"line {i}")
    return lines


def csv_rows(reader, source, *, max_rows: int = MAX_CSV_ROWS, max_field: int = MAX_CSV_FIELD_BYTES):
    """Iterate a ``csv`` reader with bounds: a field longer than ``max_field`` characters, more than
    ``max_rows`` rows, or a malformed line become :class:`InputError` naming the file and line."""
    import csv

    it = iter(reader)
    n = 0
    while True:
        try:
            row = next(it)
        except StopIteration:
            return
        except csv.Error as exc:
            raise InputError(f"malformed CSV ({exc})", source=str(source),
                             field=f"line {getattr(reader, 'line_num', '?')}") from None
        n += 1
        if n > max_rows:
            raise InputError(f"more than {max_rows} rows", source=str(source))
        for v in row.values() if isinstance(row, dict) else row:
            for x in v if isinstance(v, list) else [v]:
                if x is not None and len(x) > max_field:
                    raise InputError(f"a field of {len(x)} characters (at most {max_field})", source=str(source),
                                     field=f"line {getattr(reader, 'line_num', '?')}")
        yield row


# -- output: target checks ------------------------------------------------------------------------------


def _out_path(path, flag: str) -> Path:
    """Refuse the empty path, ``.``, ``..`` (and anything that normalises to them) and the current
    folder or one of its ancestors as an output."""
    s = os.fspath(path)
    if s.strip() == "":
        raise InputError("empty path: name the output", field=flag)
    norm = os.path.normpath(s)
    if norm in (".", "..", os.sep) or os.path.basename(norm) in ("", ".", ".."):
        raise InputError(f"{s!r} is not a name arcal can write to (name a new file or folder)", source=s, field=flag)
    p = Path(s)
    if len(os.fsencode(p.name)) > 255:
        raise InputError(f"a name of {len(os.fsencode(p.name))} bytes; a file system takes at most 255", source=s,
                         field=flag)
    try:
        real = Path(os.path.realpath(p.parent)) / p.name
        cwd = Path.cwd().resolve()
    except OSError:
        return p
    if real == cwd or real in cwd.parents:
        raise InputError("is the current folder or one above it; arcal never replaces that", source=s, field=flag)
    return p


def _lstat(p: Path):
    try:
        return os.lstat(p)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise InputError(f"cannot check: {exc.strerror}", source=str(p), field=None) from None


def _parent_dir(p: Path, flag: str) -> None:
    if not p.parent.is_dir():
        raise InputError("folder does not exist", source=str(p.parent), field=flag)


def _check_file_target(p: Path, force: bool, flag: str) -> None:
    st = _lstat(p)
    if st is None:
        return
    if stat.S_ISLNK(st.st_mode):
        raise InputError("is a symbolic link; arcal replaces only a regular file (remove the link or choose "
                         "another output)", source=str(p), field=flag)
    if stat.S_ISDIR(st.st_mode):
        raise InputError("is a folder, not a file", source=str(p), field=flag)
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"is {_kind(st.st_mode)}; arcal never replaces it", source=str(p), field=flag)
    if not force:
        raise InputError("exists already; pass --force to overwrite it", source=str(p), field=flag)


def check_can_write(path, *, force: bool = False, flag: str = "--out") -> Path:
    """Refuse an output that may not be written: an existing file unless ``force``, a folder, a
    device, a symlink, ``.``/``..``/the empty path, a missing folder."""
    p = _out_path(path, flag)
    _check_file_target(p, force, flag)
    _parent_dir(p, flag)
    return p


def _written_by_arcal(d: Path) -> bool:
    if (d / OUTPUT_MARKER).is_file():
        return True
    # folders written before the marker existed: a report or a station capture of arcal's
    for name, kinds in (("report.json", None), ("manifest.json", ("station-capture",))):
        f = d / name
        if f.is_file() and not f.is_symlink():
            try:
                j = json.loads(read_input_text(f, max_bytes=16 * 1024 * 1024))
            except (InputError, ValueError):
                continue
            if isinstance(j, dict) and (kinds is None and ("results" in j or "summary" in j)
                                        or kinds and j.get("arcal") in kinds):
                return True
    return False


def _check_dir_target(p: Path, force: bool, flag: str) -> None:
    st = _lstat(p)
    if st is None:
        return
    if stat.S_ISLNK(st.st_mode):
        raise InputError("is a symbolic link; arcal replaces only a folder it wrote", source=str(p), field=flag)
    if not stat.S_ISDIR(st.st_mode):
        what = "a file" if stat.S_ISREG(st.st_mode) else _kind(st.st_mode)
        raise InputError(f"exists and is {what}, not a folder", source=str(p), field=flag)
    try:
        empty = not any(os.scandir(p))
    except OSError as exc:
        raise InputError(f"cannot list: {exc.strerror}", source=str(p), field=flag) from None
    if empty:
        return
    if not force:
        raise InputError("exists already and is not empty; pass --force to replace it", source=str(p), field=flag)
    if not _written_by_arcal(p):
        raise InputError(f"is a folder arcal did not write (no {OUTPUT_MARKER} in it); --force replaces only "
                         "arcal's own outputs: remove it yourself or choose another --out", source=str(p), field=flag)


# -- output: the lock, what killed runs left, the renames -------------------------------------------------


def _lock(p: Path, flag: str | None):
    """The exclusive lock of output ``p`` (``.NAME.lock`` beside it), taken without waiting."""
    from filelock import FileLock, Timeout

    lock = FileLock(p.with_name(f".{aux_name(p.name)}.lock"), timeout=0)
    try:
        lock.acquire()
    except Timeout:
        raise InputError("another arcal process is writing it now; wait for it to finish or choose another output",
                         source=str(p), field=flag) from None
    except OSError as exc:
        raise _cannot_write(p, flag, exc) from None
    return lock


def _unlock(lock) -> None:
    """Remove the lock file while it is held, then release it: a writer that opened the file before it
    went finds its lock on a removed file (filelock checks the link count) and is refused."""
    with contextlib.suppress(OSError):
        os.unlink(lock.lock_file)
    lock.release()


def _remove(p: Path) -> None:
    import shutil

    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        with contextlib.suppress(OSError):
            p.unlink()


def _clean_leftovers(target: Path) -> None:
    """Remove what killed runs left beside ``target`` (its lock held by the caller), and beside every
    other output in that folder whose lock is free; an old output set aside by a kill, with nothing in
    its place, is put back first."""
    found: dict[str, list] = {}
    try:
        with os.scandir(target.parent) as it:
            for e in it:
                if m := _LEFTOVER.fullmatch(e.name):
                    found.setdefault(m[1], []).append((m[2], target.parent / e.name))
    except OSError:
        return
    for name, left in sorted(found.items()):
        out, lock = target.parent / name, None
        if name == aux_name(target.name):
            out = target
        elif name.startswith("~"):
            # another long-named output's: its name is not known here, so an old copy it set aside
            # cannot be put back; partials are removed once its lock is free, olds are left
            left = [(kind, q) for kind, q in left if kind == "partial"]
        if out != target:
            try:
                lock = _lock(out, None)
            except (InputError, OSError):
                continue  # a live writer's: left alone
        try:
            olds = sorted((q for kind, q in left if kind == "old"), key=lambda q: q.lstat().st_mtime)
            if olds and _lstat(out) is None:
                with contextlib.suppress(OSError):
                    os.rename(olds[-1], out)
            for _, q in left:
                _remove(q)
        finally:
            if lock is not None:
                _unlock(lock)


def _fsync_dir(d: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(d, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def _locked(p: Path, check, flag: str):
    """Output ``p``'s lock held while the block runs, what killed runs left removed and ``check()``
    passed again under it; yields the temporary's name, removed at the end unless renamed into place."""
    lock = _lock(p, flag)
    short = aux_name(p.name)
    tmp = p.with_name(f".{short}.partial-{os.getpid()}")
    if short != p.name:
        _LONG_NAMES[short] = p.name
    try:
        _clean_leftovers(p)
        check()
        yield tmp
    finally:
        _remove(tmp)
        _unlock(lock)
        _LONG_NAMES.pop(short, None)


def _cannot_write(p: Path, flag: str, exc: OSError) -> InputError:
    return InputError(f"cannot write: {exc.strerror}", source=str(p), field=flag)


# -- output: writers ----------------------------------------------------------------------------------


def atomic_write_bytes(path, data: bytes, *, force: bool = False, flag: str = "--out") -> Path:
    """Write ``data`` to ``path`` atomically: a hidden temporary beside it, fsync, ``os.replace``.
    An existing regular file is replaced only with ``force``; a concurrent writer is refused."""
    p = check_can_write(path, force=force, flag=flag)
    with _locked(p, lambda: _check_file_target(p, force, flag), flag) as tmp:
        try:
            # created as open() would (mode 0666 less the umask), not tempfile's private 0600
            with open(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666), "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            raise_if_signalled()  # an interrupted command publishes nothing (its temporary is removed)
            os.replace(tmp, p)
            _fsync_dir(p.parent)
        except OSError as exc:
            raise _cannot_write(p, flag, exc) from None
    return p


def atomic_write_text(path, text: str, **kw) -> Path:
    # a path's undecodable bytes (a non-UTF-8 folder name, decoded by Python as surrogates) written back as they were
    return atomic_write_bytes(path, text.encode("utf-8", "surrogateescape"), **kw)


def atomic_write_json(path, obj, **kw) -> Path:
    return atomic_write_text(path, json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n", **kw)


@contextlib.contextmanager
def atomic_output_dir(path, *, force: bool = False, flag: str = "--out"):
    """Build a folder as ``.NAME.partial-PID`` beside ``path`` (yielded); rename it into place when the
    block ends without an error or a signal. Otherwise it is removed and ``path`` is untouched; a kill
    leaves the old output in place and a temporary that the next write into that folder removes. An
    existing non-empty ``path`` is replaced only with ``force`` and only if arcal wrote it; a second
    writer of the same ``path`` is refused while the first runs."""
    p = _out_path(path, flag)
    _check_dir_target(p, force, flag)
    _parent_dir(p, flag)
    with _locked(p, lambda: _check_dir_target(p, force, flag), flag) as tmp:
        try:
            os.mkdir(tmp, 0o777)  # the umask applies, as to any new folder
            (tmp / OUTPUT_MARKER).write_text('{"arcal": "output"}\n')
        except OSError as exc:
            raise _cannot_write(p, flag, exc) from None
        yield tmp
        raise_if_signalled()  # an interrupted command publishes nothing (the temporary is removed)
        try:
            _check_dir_target(p, force, flag)
            if _lstat(p) is None:
                os.rename(tmp, p)
            else:
                old = p.with_name(f".{aux_name(p.name)}.old-{os.getpid()}")
                os.rename(p, old)
                try:
                    os.rename(tmp, p)
                except BaseException:  # (a signal, or an error, between the two renames)
                    if os.path.lexists(tmp):
                        os.rename(old, p)  # the old output back in its place
                    raise
                _remove(old)
            _fsync_dir(p.parent)
        except OSError as exc:
            raise _cannot_write(p, flag, exc) from None


# -- recorded paths ---------------------------------------------------------------------------------


def final_path(path) -> Path:
    """The path ``path`` will have once the folders being built on its way (``.NAME.partial-PID``)
    are renamed into place: paths recorded inside outputs name the final location, never a temporary
    one. ``path`` itself where none is on its way."""
    parts = Path(os.path.abspath(path)).parts
    final = [_LONG_NAMES.get(m[1], m[1]) if (m := _LEFTOVER.fullmatch(c)) and m[2] == "partial" else c
             for c in parts]
    return Path(*final) if final != list(parts) else Path(path)


def current_path(path) -> Path:
    """The inverse of :func:`final_path`: where a recorded final path lies now, while this process
    builds a folder on its way (``path`` itself otherwise)."""
    parts = Path(os.path.abspath(path)).parts
    cur, moved = Path(parts[0]), False
    for c in parts[1:]:
        building = cur / f".{aux_name(c)}.partial-{os.getpid()}"
        cur, moved = (building, True) if building.is_dir() else (cur / c, moved)
    return cur if moved else Path(path)


def to_jsonable(obj):
    """numpy arrays and scalars -> lists and floats; non-finite floats -> None (strict JSON); paths ->
    their :func:`final_path`."""
    import math

    import numpy as np

    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, Path):
        return str(final_path(obj))
    return obj
