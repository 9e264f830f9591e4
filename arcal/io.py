"""Safe file output: atomic writes (temporary file in the same folder, then rename), no clobbering.

A failed run leaves no partial file behind; an existing result is replaced only with ``force``.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from arcal.errors import InputError

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_output_dir",
    "check_can_write",
    "to_jsonable",
]


def check_can_write(path, *, force: bool = False, flag: str = "--out") -> Path:
    """Refuse to overwrite an existing file unless ``force``; check the folder exists."""
    p = Path(path)
    if p.exists() and not force:
        raise InputError("exists already; pass --force to overwrite it", source=str(p), field=flag)
    if p.exists() and p.is_dir():
        raise InputError("is a folder, not a file", source=str(p), field=flag)
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError("folder does not exist", source=str(parent), field=flag)
    return p


def atomic_write_bytes(path, data: bytes, *, force: bool = False, flag: str = "--out") -> Path:
    p = check_can_write(path, force=force, flag=flag)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent if str(p.parent) else ".")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; the result is an ordinary file
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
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
    return obj


def atomic_write_json(path, obj, **kw) -> Path:
    return atomic_write_text(path, json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n", **kw)


class atomic_output_dir:
    """Build a folder under a temporary name beside ``path``; rename it into place on success.

    On any error the temporary folder is removed and ``path`` is untouched. An existing non-empty
    ``path`` is refused unless ``force`` (then it is replaced only once the new one is complete).
    """

    def __init__(self, path, *, force: bool = False, flag: str = "--out"):
        self.path = Path(path)
        self.force = force
        if self.path.exists() and not self.path.is_dir():
            raise InputError("exists and is not a folder", source=str(self.path), field=flag)
        if self.path.exists() and any(self.path.iterdir()) and not force:
            raise InputError("exists already and is not empty; pass --force to replace it", source=str(self.path), field=flag)
        parent = self.path.parent
        if not parent.is_dir():
            raise InputError("folder does not exist", source=str(parent), field=flag)

    def __enter__(self) -> Path:
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=self.path.parent))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self.tmp, 0o777 & ~umask)  # mkdtemp makes it private; the result is an ordinary folder
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        import shutil

        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return False
        old = None
        if self.path.exists():
            old = self.path.with_name(f".{self.path.name}.old-{os.getpid()}")
            os.replace(self.path, old)
        os.replace(self.tmp, self.path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return False
