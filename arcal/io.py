"""Safe file input and output.

Input: only regular files are read (a device, a FIFO or a socket is refused at once, without opening
it for long: FIFOs are opened non-blocking), and the size is bounded while reading, never trusted
from ``st_size`` (``/dev/zero`` and ``/proc`` files report 0). CSV fields and rows are bounded.

Output: atomic writes. A file is written under a hidden temporary name in the target's folder, then
renamed into place; a folder is built under a hidden temporary name beside the target and swapped in
with one atomic exchange (``renameat2(RENAME_EXCHANGE)``), so the old output survives any kill.
Only a regular file, or a folder arcal wrote (it holds :data:`OUTPUT_MARKER`), may be replaced, and
only with ``force``; a device, a symlink, ``.``, ``..`` and the empty path are refused. Every writer
holds an exclusive lock on its target (``flock`` on a lock file in a private runtime folder, released
by the kernel when the process dies), so a concurrent writer is refused; under that lock, temporary
names left by a killed run in the same folder are removed (or an old output restored) first.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import stat
import tempfile
from pathlib import Path

from arcal.errors import InputError, raise_if_signalled
from arcal.limits import MAX_CSV_FIELD_BYTES, MAX_CSV_ROWS, MAX_INPUT_BYTES

__all__ = [
    "require_input_file",
    "read_input_bytes",
    "read_input_text",
    "csv_lines",
    "csv_rows",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_output_dir",
    "check_can_write",
    "final_path",
    "current_path",
    "to_jsonable",
    "OUTPUT_MARKER",
]

#: A file inside every folder arcal writes; only such a folder is replaced with ``--force``.
OUTPUT_MARKER = ".arcal-output"
_TMP = ".arcal-tmp-"
_OLD = ".arcal-old-"

# -- input ------------------------------------------------------------------------------------------


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISLNK(mode):
        return "a symbolic link"
    return "not a regular file"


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
        raise InputError("is a folder, expected a file", source=str(p), field=field)
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"is {_kind(st.st_mode)}, not a regular file", source=str(p), field=field)
    if st.st_size > max_bytes:
        raise InputError(f"file larger than {_mib(max_bytes)}", source=str(p), field=field)
    return p


def _mib(n: int) -> str:
    return f"{n // (1024 * 1024)} MiB" if n >= 1024 * 1024 else f"{n} bytes"


def read_input_bytes(path, *, field: str | None = None, max_bytes: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of a regular file, reading at most ``max_bytes`` (a longer file is refused while it
    is read, whatever its ``st_size``). The file is opened non-blocking, so a FIFO swapped in after
    the check cannot hang the read, and checked again on the open descriptor."""
    p = require_input_file(path, field=field, max_bytes=max_bytes)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except PermissionError:
        raise InputError("permission denied", source=str(p), field=field) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", source=str(p), field=field) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"is {_kind(st.st_mode)}, not a regular file", source=str(p), field=field)
        chunks, n = [], 0
        while True:
            b = os.read(fd, min(1 << 20, max_bytes + 1 - n))
            if not b:
                break
            chunks.append(b)
            n += len(b)
            if n > max_bytes:
                raise InputError(f"file larger than {_mib(max_bytes)}", source=str(p), field=field)
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", source=str(p), field=field) from None
    finally:
        os.close(fd)
    return b"".join(chunks)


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
        values = row.values() if isinstance(row, dict) else row
        for v in values:
            vals = v if isinstance(v, list) else [v]
            for x in vals:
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


def _parent_dir(p: Path, flag: str) -> Path:
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError("folder does not exist", source=str(parent), field=flag)
    return parent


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


# -- output: locks, stale temporaries, renames ---------------------------------------------------------


def _lock_dir() -> Path:
    base = os.environ.get("XDG_RUNTIME_DIR")
    if not base or not os.path.isdir(base):
        base = tempfile.gettempdir()
    d = Path(base) / f"arcal-locks-{os.getuid()}"
    try:
        d.mkdir(mode=0o700, exist_ok=True)
        st = os.lstat(d)
        if stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid():
            return d
    except OSError:
        pass
    return Path(tempfile.mkdtemp(prefix="arcal-locks-"))  # someone else's folder: a private one


class _TargetLock:
    """An exclusive, non-blocking ``flock`` on a lock file named after the target's real path."""

    def __init__(self, target: Path, flag: str | None, *, wait: bool = False):
        import fcntl
        import hashlib

        real = os.path.join(os.path.realpath(target.parent if str(target.parent) else "."), target.name)
        key = hashlib.sha256(real.encode("utf-8", "surrogateescape")).hexdigest()[:32]
        self.fd = os.open(_lock_dir() / f"{key}.lock", os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o600)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            os.close(self.fd)
            self.fd = None
            raise InputError("another arcal process is writing it now; wait for it to finish or choose another "
                             "output", source=str(target), field=flag) from None

    def release(self):
        if self.fd is not None:
            os.close(self.fd)  # closing drops the flock
            self.fd = None

    def __del__(self):
        self.release()


def _remove(p: Path):
    import shutil

    try:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink()
    except OSError:
        pass


def _clean_stale_for(target: Path):
    """With the target's lock held: remove temporaries a killed run left for ``target``; if the
    target is missing and a killed swap left the old output under its old-name, restore it."""
    parent = target.parent if str(target.parent) else Path(".")
    name = target.name
    tmps, olds = [], []
    try:
        with os.scandir(parent) as it:
            for e in it:
                if e.name.startswith(f".{name}{_TMP}"):
                    tmps.append(parent / e.name)
                elif e.name.startswith(f".{name}{_OLD}"):
                    olds.append(parent / e.name)
    except OSError:
        return
    if olds and _lstat(target) is None:
        keep = max(olds, key=lambda q: q.stat().st_mtime)
        try:
            os.rename(keep, target)
            olds.remove(keep)
        except OSError:
            pass
    for q in tmps + olds:
        _remove(q)


def _clean_stale(target: Path):
    """Remove what killed runs left in ``target``'s folder: for ``target`` (its lock held by the
    caller) and for every other target there whose lock is free (no live writer)."""
    _clean_stale_for(target)
    parent = target.parent if str(target.parent) else Path(".")
    others = set()
    try:
        with os.scandir(parent) as it:
            for e in it:
                for mark in (_TMP, _OLD):
                    if e.name.startswith(".") and mark in e.name:
                        others.add(e.name[1:].rpartition(mark)[0])
    except OSError:
        return
    for other in sorted(others - {target.name}):
        if not other:
            continue
        try:
            lock = _TargetLock(parent / other, None)
        except (InputError, OSError):
            continue  # a live writer: leave its temporaries alone
        try:
            _clean_stale_for(parent / other)
        finally:
            lock.release()


_RENAME_NOREPLACE, _RENAME_EXCHANGE = 1, 2


def _renameat2(src: Path, dst: Path, flags: int) -> bool:
    """Linux ``renameat2``; False where the kernel, libc or filesystem lacks it."""
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd = -100
    r = fn(ctypes.c_int(at_fdcwd), os.fsencode(str(src)), ctypes.c_int(at_fdcwd), os.fsencode(str(dst)),
           ctypes.c_uint(flags))
    if r == 0:
        return True
    e = ctypes.get_errno()
    if e in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(e, os.strerror(e), str(dst))


def _rename_noreplace(src: Path, dst: Path, flag: str | None):
    try:
        if _renameat2(src, dst, _RENAME_NOREPLACE):
            return
        if _lstat(dst) is not None:
            raise FileExistsError(errno.EEXIST, "exists", str(dst))
        os.rename(src, dst)  # the target's lock keeps other arcal writers out
    except FileExistsError:
        raise InputError("exists already (written by another process meanwhile); pass --force to overwrite it",
                         source=str(dst), field=flag) from None


@contextlib.contextmanager
def _signals_blocked():
    import signal

    sigs = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    except (AttributeError, ValueError, OSError):
        old = None
    try:
        yield
    finally:
        if old is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _fsync_dir(d: Path):
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _umask() -> int:
    """The process's umask, read from ``/proc/self/status`` (Linux 4.7+). Elsewhere it is set and set
    back, the only portable way: a file another thread creates at that instant gets mode 0666."""
    try:
        with open("/proc/self/status", "rb") as f:
            for line in f:
                if line.startswith(b"Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    u = os.umask(0)
    os.umask(u)
    return u


# -- output: writers ----------------------------------------------------------------------------------


def atomic_write_bytes(path, data: bytes, *, force: bool = False, flag: str = "--out") -> Path:
    """Write ``data`` to ``path`` atomically: a hidden temporary in the same folder, fsync, rename.
    An existing regular file is replaced only with ``force``; a concurrent writer is refused."""
    p = check_can_write(path, force=force, flag=flag)
    parent = _parent_dir(p, flag)
    lock = _TargetLock(p, flag)
    tmp = None
    try:
        _clean_stale(p)
        _check_file_target(p, force, flag)  # again, under the lock
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}{_TMP}", dir=parent)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it private; the result is an ordinary file
        raise_if_signalled()  # an interrupted command publishes nothing (its temporary is removed)
        if _lstat(p) is not None:
            _check_file_target(p, True, flag)
            os.replace(tmp, p)
        else:
            _rename_noreplace(Path(tmp), p, flag)
        tmp = None
        _fsync_dir(parent)
    except OSError as exc:
        raise InputError(f"cannot write: {exc.strerror}", source=str(p), field=flag) from None
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        lock.release()
    return p


def atomic_write_text(path, text: str, **kw) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"), **kw)


def to_jsonable(obj):
    """numpy arrays and scalars -> lists and floats; non-finite floats -> None (strict JSON)."""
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


def atomic_write_json(path, obj, **kw) -> Path:
    return atomic_write_text(path, json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n", **kw)


#: temporary build folder -> the final path it becomes (for paths recorded inside outputs)
_BUILDING: dict[str, str] = {}


def final_path(path) -> Path:
    """The path ``path`` will have once the atomic folder writes under way have been renamed into
    place: recorded paths name the final location, never a temporary build folder."""
    s = os.path.abspath(os.fspath(path))
    moved = False
    for _ in range(len(_BUILDING) + 1):
        for tmp, final in sorted(_BUILDING.items(), key=lambda kv: -len(kv[0])):  # innermost first
            if s == tmp or s.startswith(tmp + os.sep):
                s, moved = final + s[len(tmp):], True
                break
        else:
            break
    return Path(s) if moved else Path(path)


def current_path(path) -> Path:
    """The inverse of :func:`final_path`: where a recorded final path lies now, while the folder that
    will hold it is still being built under its temporary name (the path itself otherwise)."""
    s = os.path.abspath(os.fspath(path))
    moved = False
    for _ in range(len(_BUILDING) + 1):
        for tmp, final in sorted(_BUILDING.items(), key=lambda kv: len(kv[1])):  # outermost first
            if s == final or s.startswith(final + os.sep):
                s, moved = tmp + s[len(final):], True
                break
        else:
            break
    return Path(s) if moved else Path(path)


class atomic_output_dir:
    """Build a folder under a hidden temporary name beside ``path``; swap it into place on success.

    On any error (or signal) the temporary folder is removed and ``path`` is untouched; a kill leaves
    the old output in place and a temporary that the next write into that folder removes. An existing
    non-empty ``path`` is replaced only with ``force`` and only if arcal wrote it. A second writer of
    the same ``path`` is refused while the first runs.
    """

    def __init__(self, path, *, force: bool = False, flag: str = "--out"):
        self.path = _out_path(path, flag)
        self.force = force
        self.flag = flag
        _check_dir_target(self.path, force, flag)
        self.parent = _parent_dir(self.path, flag)
        self.tmp = None
        self.lock = _TargetLock(self.path, flag)

    def __enter__(self) -> Path:
        try:
            _clean_stale(self.path)
            _check_dir_target(self.path, self.force, self.flag)  # again, under the lock
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}{_TMP}", dir=self.parent))
            os.chmod(self.tmp, 0o777 & ~_umask())  # mkdtemp makes it private; the result is an ordinary folder
            (self.tmp / OUTPUT_MARKER).write_text('{"arcal": "output"}\n')
        except OSError as exc:
            self._cleanup()
            raise InputError(f"cannot write: {exc.strerror}", source=str(self.path), field=self.flag) from None
        except BaseException:
            self._cleanup()
            raise
        self._key = os.path.abspath(self.tmp)
        _BUILDING[self._key] = os.path.abspath(self.path)
        return self.tmp

    def _cleanup(self):
        _BUILDING.pop(getattr(self, "_key", None), None)
        if self.tmp is not None:
            _remove(self.tmp)
            self.tmp = None
        self.lock.release()

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            self._cleanup()
            return False
        try:
            raise_if_signalled()  # an interrupted command publishes nothing (the temporary is removed)
            self._swap()
        except OSError as exc:
            self._cleanup()
            raise InputError(f"cannot write: {exc.strerror}", source=str(self.path), field=self.flag) from None
        except BaseException:
            self._cleanup()
            raise
        self._cleanup()
        return False

    def _swap(self):
        _check_dir_target(self.path, self.force, self.flag)
        if _lstat(self.path) is None:
            _rename_noreplace(self.tmp, self.path, self.flag)
            self.tmp = None
        elif _renameat2(self.tmp, self.path, _RENAME_EXCHANGE):
            pass  # self.tmp now holds the old output: removed by _cleanup (or by the next run)
        else:
            old = self.parent / f".{self.path.name}{_OLD}{os.getpid()}"
            with _signals_blocked():  # a kill -9 here is repaired by the next run (_clean_stale_for)
                os.rename(self.path, old)
                os.rename(self.tmp, self.path)
            self.tmp = None
            _remove(old)
        _fsync_dir(self.parent)
