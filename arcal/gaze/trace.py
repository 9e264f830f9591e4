"""Gaze traces: where the eyes fixate over time, simulated or read from a recorded log.

A trace is a time series of the fixated point ``F(t)`` in the headset frame of
``docs/conventions.md`` (metres; x right, y up, view direction -z), one row per sample, with the
event the sample belongs to: ``fixation``, ``saccade``, ``pursuit``, ``vergence`` or ``blink``
(recorded logs may also say ``dropout``; rows without a gaze have NaN coordinates).

CSV layouts read by :func:`read_trace`
--------------------------------------
``fixation`` (what :func:`write_trace` writes)
    ``t_s, fx_m, fy_m, fz_m[, event]``: the fixated point. Blinks and tracker dropouts are rows
    with empty ``fx_m, fy_m, fz_m``.
``eye-directions`` (what eye trackers report)
    ``t_s, left_dx, left_dy, left_dz, right_dx, right_dy, right_dz[, event]``: each eye's gaze
    direction (its visual axis; any length) in the headset frame. The fixated point is where the
    two visual axes, drawn from each eye's no-parallax point N(theta), pass closest (the midpoint
    of their common perpendicular); this needs the user's eye model. Empty rows are dropouts.

Columns are found by name (others are ignored; a name given twice is refused); rows are numbered by
their line in the file (the header is row 1), blank lines skipped; a line longer than
:data:`MAX_LINE_CHARS` is refused. :func:`write_trace` writes every float with the shortest digits
that read back as the same float64.

The simulator's saccades follow the main sequence
-------------------------------------------------
Saccade duration grows linearly with amplitude, ``D = 21 ms + 2.2 ms/deg * A`` (the relation
collected in R. H. S. Carpenter, *Movements of the Eyes*, 2nd ed., Pion, London, 1988; the
amplitude-duration-peak-velocity relation is the "main sequence" of A. T. Bahill, M. R. Clark and
L. Stark, "The main sequence, a tool for studying human eye movements", Mathematical Biosciences
24:191-204, 1975). The angular position follows a raised cosine, ``A (1 - cos(pi tau)) / 2``, so
the peak velocity is ``(pi / 2) A / D``: 245 deg/s at 5 deg, 365 deg/s at 10 deg, 483 deg/s at
20 deg, which saturates towards ~500 deg/s as the main sequence does for the amplitudes of natural
viewing (most below 15 deg; Bahill, Adler and Stark, Invest. Ophthalmol. 14:468-469, 1975). Real
velocity profiles are skewed for long saccades (Van Opstal and Van Gisbergen, Vision Res.
27:731-745, 1987); the symmetric profile keeps amplitude, duration and peak velocity on the
main sequence.
"""

from __future__ import annotations

import csv
import math
import os
import re
import stat
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from arcal.errors import ArcalValueError, InputError

__all__ = [
    "EVENTS",
    "GazeTrace",
    "saccade_duration_s",
    "saccade_peak_velocity_rad_s",
    "simulate_trace",
    "write_trace",
    "read_trace",
    "trace_csv_bytes",
    "trace_csv_text",
    "MAX_TRACE_BYTES",
    "MAX_LINE_CHARS",
    "fixation_from_eye_directions",
    "fixation_point",
    "LAYOUTS",
    "ALL_EVENTS",
    "event_codes",
]

#: Event labels of a simulated trace (a recorded log may add ``dropout``).
EVENTS = ("fixation", "saccade", "pursuit", "vergence", "blink")
#: The two CSV layouts :func:`read_trace` reads.
LAYOUTS = {
    "fixation": ("t_s", "fx_m", "fy_m", "fz_m"),
    "eye-directions": ("t_s", "left_dx", "left_dy", "left_dz", "right_dx", "right_dy", "right_dz"),
}
#: Every label a trace may carry; event codes index this tuple.
ALL_EVENTS = EVENTS + ("dropout",)
_KNOWN_EVENTS = ALL_EVENTS
_CODE = {e: i for i, e in enumerate(ALL_EVENTS)}


def _rows_finite(X: np.ndarray) -> np.ndarray:
    """(n,) bool: rows of ``X`` (n, k) whose entries are all finite (column by column: several
    times faster than ``np.isfinite(X).all(axis=1)`` on a few columns)."""
    fin = np.isfinite(X)
    ok = fin[:, 0].copy()
    for j in range(1, X.shape[1]):
        ok &= fin[:, j]
    return ok


def event_codes(labels) -> np.ndarray:
    """Labels (str) -> codes into :data:`ALL_EVENTS` (int8)."""
    try:
        return np.array([_CODE[str(x)] for x in labels], np.int8)
    except KeyError as exc:
        raise ArcalValueError(f"unknown event {exc.args[0]!r}; known: {', '.join(ALL_EVENTS)}") from None

#: Main-sequence duration (Carpenter 1988): D = 21 ms + 2.2 ms per degree of amplitude.
SACCADE_DURATION_INTERCEPT_S = 0.021
SACCADE_DURATION_SLOPE_S_PER_DEG = 0.0022

#: Traces are at most this large on disk (one hour at 1000 Hz is about 300 MB).
MAX_TRACE_BYTES = 2 * 1024 ** 3


@dataclass(frozen=True)
class GazeTrace:
    """A gaze trace: sample times, fixated points (NaN rows without gaze) and event labels.

    Parameters
    ----------
    t_s : (n,) float, seconds, strictly increasing
    fixation_m : (n, 3) float, metres, headset frame; NaN rows for blinks and dropouts
    event_code : (n,) int, index into :data:`ALL_EVENTS` (``event`` gives the labels)
    source : str
        The file it was read from (for messages), or ``""``.
    """

    t_s: np.ndarray
    fixation_m: np.ndarray
    event_code: np.ndarray
    source: str = ""
    layout: str = "fixation"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        t = np.asarray(self.t_s, float).reshape(-1)
        F = np.asarray(self.fixation_m, float).reshape(-1, 3)
        ev = np.asarray(self.event_code).reshape(-1)
        if ev.dtype.kind in "US":
            ev = event_codes(ev)
        ev = ev.astype(np.int8)
        if not (len(t) == len(F) == len(ev)):
            raise ArcalValueError("t_s, fixation_m and event must have the same length")
        if len(t) < 2:
            raise ArcalValueError("a trace needs at least two samples")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ArcalValueError("sample times must be finite and strictly increasing")
        if ev.min() < 0 or ev.max() >= len(ALL_EVENTS):
            raise ArcalValueError("event codes must index ALL_EVENTS")
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "fixation_m", F)
        object.__setattr__(self, "event_code", ev)
        object.__setattr__(self, "_valid", _rows_finite(F))

    @property
    def event(self) -> np.ndarray:
        """(n,) str labels."""
        return np.array(ALL_EVENTS)[self.event_code]

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def valid(self) -> np.ndarray:
        """(n,) bool: samples with a gaze (not a blink or dropout)."""
        return self._valid

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    @property
    def rate_hz(self) -> float:
        """Median sampling rate (Hz)."""
        return float(1.0 / np.median(np.diff(self.t_s)))


# -- the main sequence -----------------------------------------------------------------------------


def saccade_duration_s(amplitude_rad):
    """Main-sequence duration (seconds) of a saccade of ``amplitude_rad``: 21 ms + 2.2 ms/deg."""
    return SACCADE_DURATION_INTERCEPT_S + SACCADE_DURATION_SLOPE_S_PER_DEG * np.degrees(amplitude_rad)


def saccade_peak_velocity_rad_s(amplitude_rad):
    """Peak angular velocity (rad/s) of the simulator's raised-cosine saccade: (pi/2) A / D."""
    return 0.5 * math.pi * np.asarray(amplitude_rad, float) / saccade_duration_s(amplitude_rad)


# -- simulation -------------------------------------------------------------------------------------


def fixation_point(direction, distance_m):
    """Point at ``distance_m`` (...) along unit ``direction`` (..., 3) from the headset origin."""
    return np.asarray(direction, float) * np.asarray(distance_m, float)[..., None]


def _unit(az, el):
    """Direction with azimuth ``az`` (towards +x) and elevation ``el`` (up), radians."""
    return np.array([math.cos(el) * math.sin(az), math.sin(el), -math.cos(el) * math.cos(az)])


def _az_el(d):
    return math.atan2(d[0], -d[2]), math.asin(max(-1.0, min(1.0, d[1])))


def _slerp(d0, d1, w):
    """Unit directions between d0 and d1 (great circle) at weights ``w`` (...,) in [0, 1]."""
    om = math.acos(max(-1.0, min(1.0, float(d0 @ d1))))
    w = np.asarray(w, float)[..., None]
    if om < 1e-12:
        return np.broadcast_to(d0, w.shape[:-1] + (3,)).copy()
    return (np.sin((1.0 - w) * om) * d0 + np.sin(w * om) * d1) / math.sin(om)


def simulate_trace(duration_s: float, rate_hz: float, *, seed: int = 0, depth_range_m=(0.3, 3.0),
                   max_azimuth_deg: float = 25.0, max_elevation_deg: float = 15.0) -> GazeTrace:
    """A synthetic trace: fixations, main-sequence saccades, smooth pursuit, vergence changes
    between content depths and blinks, sampled at ``rate_hz`` for ``duration_s``.

    Every movement starts and ends in a fixation. Fixations last 150-500 ms; saccades have
    amplitudes 1-20 deg and the main-sequence duration (module docstring); pursuit moves at 5-25 deg/s
    for 0.4-1.2 s; vergence changes move the fixated depth (log-uniform in ``depth_range_m``, at
    least 0.25 D away) along a raised cosine in diopters over 0.4-0.8 s at a constant direction;
    blinks last 100-300 ms (no gaze). Directions stay within +-``max_azimuth_deg`` and
    +-``max_elevation_deg`` of straight ahead. Seeded: the same arguments give the same trace.
    """
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ArcalValueError(f"duration must be positive, got {duration_s!r} s")
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise ArcalValueError(f"rate must be positive, got {rate_hz!r} Hz")
    lo, hi = float(depth_range_m[0]), float(depth_range_m[1])
    if not (0.05 <= lo < hi):
        raise ArcalValueError("depth range must satisfy 0.05 m <= near < far")
    n = int(math.floor(duration_s * rate_hz + 1e-9))
    if n < 2:
        raise ArcalValueError("duration x rate gives fewer than two samples")
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate_hz
    F = np.full((n, 3), np.nan)
    codes = np.zeros(n, np.int8)
    amax, emax = math.radians(max_azimuth_deg), math.radians(max_elevation_deg)

    d = _unit(0.0, 0.0)
    r = 1.0
    tc = 0.0  # time of the current segment's start
    movement_next = False

    def fill(t0, t1, code, fn):
        """Samples in [t0, t1): ``fn(tau)`` of the segment's fraction ``tau``, or the point ``fn``
        itself where it is an array (a fixation), or nothing (None: no gaze)."""
        i0 = int(math.ceil(t0 * rate_hz - 1e-9))
        i1 = min(int(math.ceil(t1 * rate_hz - 1e-9)), n)
        if i1 > i0:
            if isinstance(fn, np.ndarray):
                F[i0:i1] = fn
            elif fn is not None:
                F[i0:i1] = fn((t[i0:i1] - t0) / (t1 - t0))
            codes[i0:i1] = code

    def inside(dd):
        az, el = _az_el(dd)
        return abs(az) <= amax and abs(el) <= emax

    while tc < duration_s:
        if not movement_next:
            dur = rng.uniform(0.15, 0.5)
            fill(tc, tc + dur, 0, fixation_point(d, r))
            tc += dur
            movement_next = True
            continue
        movement_next = False
        kind = rng.choice(4, p=[0.45, 0.2, 0.2, 0.15])
        if kind == 0 or kind == 1:  # saccade or pursuit: a rotation of the direction at constant depth
            for _ in range(50):
                if kind == 0:
                    amp = math.radians(rng.uniform(1.0, 20.0))
                    dur = float(saccade_duration_s(amp))
                else:
                    speed = math.radians(rng.uniform(5.0, 25.0))
                    dur = rng.uniform(0.4, 1.2)
                    amp = speed * dur
                phi = rng.uniform(0, 2 * math.pi)
                az0, el0 = _az_el(d)
                d1 = _unit(az0 + amp * math.cos(phi) / max(math.cos(el0), 0.5), el0 + amp * math.sin(phi))
                # the angle actually turned (great circle): rescale the duration to it for saccades
                amp_true = math.acos(max(-1.0, min(1.0, float(d @ d1))))
                if inside(d1) and amp_true > 1e-4:
                    break
            else:
                d1 = _unit(0.0, 0.0)
                amp_true = math.acos(max(-1.0, min(1.0, float(d @ d1))))
            if kind == 0:
                dur = float(saccade_duration_s(amp_true))
                prof = lambda tau: 0.5 * (1.0 - np.cos(math.pi * tau))  # noqa: E731
            else:
                prof = lambda tau: tau  # noqa: E731
            fill(tc, tc + dur, 1 if kind == 0 else 2,
                 lambda tau, d0=d, d1=d1, r=r, prof=prof: fixation_point(_slerp(d0, d1, prof(tau)), r))
            d = d1
        elif kind == 2:  # vergence: depth change along a raised cosine in diopters
            D0 = 1.0 / r
            for _ in range(50):
                r1 = math.exp(rng.uniform(math.log(lo), math.log(hi)))
                if abs(1.0 / r1 - D0) >= 0.25:
                    break
            D1 = 1.0 / r1
            dur = rng.uniform(0.4, 0.8)
            fill(tc, tc + dur, 3,
                 lambda tau, d=d, D0=D0, D1=D1: fixation_point(
                     np.broadcast_to(d, tau.shape + (3,)), 1.0 / (D0 + (D1 - D0) * 0.5 * (1 - np.cos(math.pi * tau)))))
            r = r1
        else:  # blink: no gaze; the eyes come back where they were
            dur = rng.uniform(0.1, 0.3)
            fill(tc, tc + dur, 4, None)
        tc += dur
    return GazeTrace(t, F, codes, meta={"seed": seed, "rate_hz": rate_hz, "simulated": True})


# -- files ------------------------------------------------------------------------------------------

#: A line of a trace CSV is at most this many characters (a row of numbers needs about 200); a
#: longer line is refused, naming its row.
MAX_LINE_CHARS = 128 * 1024
#: pyarrow's CSV block (bytes): far longer than any line the fast path takes (it first checks that
#: none reaches MAX_LINE_CHARS bytes), so no row straddles more than two blocks.
_BLOCK_BYTES = 1 << 20
_BOM = b"\xef\xbb\xbf"
_HEADER = ",".join(LAYOUTS["fixation"]) + ",event"
_EMPTY_EVENT, _UNKNOWN_EVENT = -2, -1
#: Line breaks, as pyarrow's reader and Python's csv know them (not str.splitlines' form feeds etc.)
_LINE_BREAK = re.compile(r"\r\n|\r|\n")


#: Rows per part of the CSV that :func:`trace_csv_bytes` formats in its own thread.
_WRITE_PART_ROWS = 1 << 17


def _coordinate_column(v: np.ndarray, gap: np.ndarray):
    """One coordinate for the CSV writer, empty where ``gap``. Runs of the same value (a fixation
    holds its point) are formatted once, as Arrow's writer formats a float (its cast to string),
    and repeated: the same text, less formatting. Runs are of identical bits (0.0 and -0.0 differ)
    and of one kind, with or without gaze."""
    import pyarrow as pa
    import pyarrow.compute as pc

    mask = gap if gap.any() else None
    if len(v) < 2:
        return pa.array(v, pa.float64(), mask=mask)
    bits = v.view(np.int64)
    new = np.empty(len(v), bool)
    new[0] = True
    np.not_equal(bits[1:], bits[:-1], out=new[1:])
    if mask is not None:
        new[1:] |= gap[1:] != gap[:-1]
    starts = np.flatnonzero(new)
    if len(starts) > 0.75 * len(v):  # few repeats: formatting each value is cheaper
        return pa.array(v, pa.float64(), mask=mask)
    text = pc.cast(pa.array(v[starts], pa.float64(), mask=None if mask is None else gap[starts]), pa.string())
    return text.take(pa.array(np.cumsum(new, dtype=np.int32) - 1))


def _csv_part(trace: GazeTrace, a: int, b: int):
    """Rows ``a:b`` of the trace as CSV lines (no header)."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    F = trace.fixation_m[a:b]
    gap = ~trace.valid[a:b]
    cols = {"t_s": pa.array(trace.t_s[a:b], pa.float64())}
    for k, name in enumerate(LAYOUTS["fixation"][1:]):
        cols[name] = _coordinate_column(np.ascontiguousarray(F[:, k]), gap)
    cols["event"] = pa.DictionaryArray.from_arrays(pa.array(trace.event_code[a:b], pa.int8()),
                                                   pa.array(ALL_EVENTS, pa.string()))
    out = pa.BufferOutputStream()
    # labels and numbers never need quotes (the header is written without them by the caller)
    pacsv.write_csv(pa.table(cols), out, pacsv.WriteOptions(include_header=False, quoting_style="none",
                                                            batch_size=1 << 16))
    return out.getvalue()


#: The longest row :func:`_csv_buffer` can write: four floats of at most 24 characters, four commas,
#: the longest label and the line break.
_MAX_ROW_BYTES = 4 * 24 + 4 + max(len(e) for e in ALL_EVENTS) + 1


def _csv_buffer(trace: GazeTrace):
    """The trace as CSV in the ``fixation`` layout: a pyarrow buffer of ASCII bytes (no copy).

    Formatting the floats is most of the work: a long trace is formatted in parts on two threads
    (Arrow releases the GIL), each part copied in order into one buffer allocated for the longest
    rows (its untouched tail is never faulted in): the same bytes as one part, one copy of the
    output, and the parts' memory reused."""
    import pyarrow as pa

    n = len(trace)
    head = (_HEADER + "\n").encode("ascii")
    out = pa.allocate_buffer(len(head) + n * _MAX_ROW_BYTES)
    w = pa.FixedSizeBufferWriter(out)
    w.write(head)
    bounds = [(a, min(a + _WRITE_PART_ROWS, n)) for a in range(0, n, _WRITE_PART_ROWS)]
    if len(bounds) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(2) as pool:
            for part in pool.map(lambda ab: _csv_part(trace, *ab), bounds):
                w.write(part)
    else:
        w.write(_csv_part(trace, 0, n))
    return out.slice(0, w.tell())


def trace_csv_bytes(trace: GazeTrace) -> bytes:
    """The trace as CSV in the ``fixation`` layout (ASCII bytes). Every float is written with the
    shortest digits that read back as the same float64 (Arrow's formatter: ``0``, ``0.001``,
    ``1e-7``, ``-0``); rows without gaze leave ``fx_m, fy_m, fz_m`` empty."""
    return _csv_buffer(trace).to_pybytes()


def trace_csv_text(trace: GazeTrace) -> str:
    """:func:`trace_csv_bytes` as text."""
    return trace_csv_bytes(trace).decode("ascii")


def write_trace(path, trace: GazeTrace, *, force: bool = False) -> Path:
    """Write ``trace`` as CSV (``fixation`` layout, :func:`trace_csv_bytes`), atomically; its floats
    read back exactly."""
    from arcal.io import atomic_write_bytes

    return atomic_write_bytes(path, memoryview(_csv_buffer(trace)), force=force)


def _open_trace(path) -> Path:
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise InputError("no such file", source=str(p)) from None
    except PermissionError:
        raise InputError("permission denied", source=str(p)) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", source=str(p)) from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError("is a folder, expected a gaze trace CSV", source=str(p))
    _check_trace_stat(p, st)
    return p


def _check_trace_stat(p: Path, st) -> None:
    if not stat.S_ISREG(st.st_mode):
        raise InputError("is not a regular file, expected a gaze trace CSV", source=str(p))
    if st.st_size > MAX_TRACE_BYTES:
        limit = (f"{MAX_TRACE_BYTES / 1024 ** 3:g} GiB" if MAX_TRACE_BYTES >= 1024 ** 3
                 else f"{MAX_TRACE_BYTES} bytes")
        raise InputError(f"file larger than {limit} ({st.st_size} bytes)", source=str(p))
    if st.st_size == 0:
        raise _empty_file(str(p))


def _map_trace(p: Path):
    """The file's bytes memory-mapped read-only (no copy: a trace is hundreds of MB). Opened by
    :func:`arcal.io.open_input`, the opening of every input (non-blocking: a FIFO swapped in cannot
    hang it; checked again on the open descriptor: a regular file within MAX_TRACE_BYTES), not empty."""
    import mmap

    from arcal.io import open_input

    with open_input(p, max_bytes=MAX_TRACE_BYTES) as f:
        st = os.fstat(f.fileno())
        _check_trace_stat(p, st)
        try:
            return mmap.mmap(f.fileno(), st.st_size, access=mmap.ACCESS_READ)  # keeps its own descriptor
        except OSError as exc:
            raise InputError(f"cannot read: {exc.strerror}", source=str(p)) from None


def _empty_file(src):
    return InputError("empty file; expected a header " + _HEADER, source=src)


def _long_line(src, lineno, n):
    return InputError(f"row {lineno}: a line of {n} characters (at most {MAX_LINE_CHARS}); not a gaze trace row",
                      source=src)


@dataclass(frozen=True)
class _Header:
    """What a trace's header says: its layout and where its columns are."""

    names: tuple
    layout: str
    idx: tuple  # positions of the layout's columns (time first)
    ev_idx: int | None  # position of ``event``, if any

    @property
    def cols(self):
        return LAYOUTS[self.layout]


def _parse_header(line: str, src: str) -> _Header:
    """The header row: its layout (the first whose columns are all present); a column named twice
    is refused (which one is meant would be a guess)."""
    try:
        header = [h.strip() for h in next(csv.reader([line]))]
    except csv.Error as exc:
        raise InputError(f"malformed CSV header ({exc})", source=src, field="header") from None
    first = {}
    for k, h in enumerate(header):
        if h and h in first:
            raise InputError(f"column {h!r} appears twice in the header (columns {first[h] + 1} and {k + 1})",
                             source=src, field="header")
        first.setdefault(h, k)
    for name, cols in LAYOUTS.items():
        if all(c in first for c in cols):
            return _Header(tuple(header), name, tuple(first[c] for c in cols), first.get("event"))
    raise InputError(f"header {','.join(header)!r} is neither layout: "
                     + " or ".join(",".join(c) for c in LAYOUTS.values()), source=src, field="header")


def _event_code(label: str, *, has_coords: bool, has_event_column: bool):
    """The code of a (stripped) event label; a row without one is a dropout when it has no
    coordinates, a fixation in a log without an event column, and refused otherwise (None)."""
    if label:
        return _CODE.get(label, _UNKNOWN_EVENT)
    if not has_coords:
        return _CODE["dropout"]
    return None if has_event_column else _CODE["fixation"]


def _parse_row(row, lineno: int, hd: _Header, src: str):
    """One data row of the reference parser: ``(t, coordinates, event code)``, or None for a blank
    row. Every refusal names the row (its line in the file) and the column."""
    if not row or all(not c.strip() for c in row):
        return None
    if len(row) < len(hd.names):
        raise InputError(f"row {lineno}: {len(row)} fields, the header has {len(hd.names)}", source=src)
    cols = hd.cols
    ts = row[hd.idx[0]].strip()
    try:
        t = float(ts)
    except ValueError:
        raise InputError(f"row {lineno}: not a number: {ts!r}", source=src, field="t_s") from None
    vals = [row[i].strip() for i in hd.idx[1:]]
    nums = [math.nan] * len(vals)
    if any(vals):
        for k, v in enumerate(vals):
            try:
                nums[k] = float(v)
            except ValueError:
                raise InputError(f"row {lineno}: not a number: {v!r} (leave all coordinates empty for a blink "
                                 "or dropout)", source=src, field=cols[1 + k]) from None
            if not math.isfinite(nums[k]):
                raise InputError(f"row {lineno}: not finite: {v!r}", source=src, field=cols[1 + k])
    ev = row[hd.ev_idx].strip() if hd.ev_idx is not None else ""
    code = _event_code(ev, has_coords=any(vals), has_event_column=hd.ev_idx is not None)
    if code == _UNKNOWN_EVENT:
        raise InputError(f"row {lineno}: unknown event {ev!r} (known: {', '.join(_KNOWN_EVENTS)})",
                         source=src, field="event")
    if code is None:
        raise InputError(f"row {lineno}: empty event", source=src, field="event")
    return t, nums, code


def _read_reference(src: str, text: str, viewer) -> GazeTrace:
    """The row-by-row parser (Python's csv): the reference the fast path agrees with, used for the
    files the fast path does not take (and to word its refusals)."""
    lines = _LINE_BREAK.split(text)
    if lines and lines[-1] == "":
        lines.pop()  # after the last line break
    if not lines or not lines[0].strip():
        raise _empty_file(src)
    if len(lines[0]) > MAX_LINE_CHARS:
        raise _long_line(src, 1, len(lines[0]))
    hd = _parse_header(lines[0], src)
    for i, line in enumerate(lines[1:], start=2):
        if len(line) > MAX_LINE_CHARS:
            raise _long_line(src, i, len(line))
    n_max = len(lines) - 1
    t = np.empty(n_max)
    X = np.full((n_max, len(hd.cols) - 1), np.nan)
    codes = np.empty(n_max, np.int8)
    linenos = np.empty(n_max, np.int64)
    rows = csv.reader(lines[1:])
    n, lineno = 0, 1
    while True:
        lineno += 1
        try:
            row = next(rows)
        except StopIteration:
            break
        except csv.Error as exc:
            raise InputError(f"row {lineno}: malformed CSV ({exc})", source=src) from None
        parsed = _parse_row(row, lineno, hd, src)
        if parsed is None:
            continue
        t[n], X[n], codes[n] = parsed
        linenos[n] = lineno
        n += 1
    return _finish(src, hd, t[:n], X[:n], codes[:n], lambda i: int(linenos[i]), viewer)


def _finish(src: str, hd: _Header, t, X, codes, line_of, viewer) -> GazeTrace:
    """The checks across rows (both parsers): at least two samples, finite and strictly increasing
    times, fixated points in front and within 10 km, forward gaze directions. ``line_of(i)``: the
    line of sample ``i`` in the file."""
    n = len(t)
    if n < 2:
        raise InputError("fewer than two samples", source=src)
    fin = np.isfinite(t)
    if not fin.all():
        i = int(np.argmin(fin))
        raise InputError(f"row {line_of(i)}: non-finite time {float(t[i])!r}", source=src, field="t_s")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise InputError(f"row {line_of(i)}: times must increase strictly ({float(t[i])!r} after {float(t[i - 1])!r})",
                         source=src, field="t_s")
    if hd.layout == "fixation":
        F = X
        # rows without gaze are NaN: they compare False
        behind = np.flatnonzero(F[:, 2] >= 0)
        if behind.size:
            raise InputError(f"row {line_of(int(behind[0]))}: the fixated point must lie in front of the viewer "
                             "(fz_m < 0; the view direction is -z)", source=src, field="fz_m")
        far = np.empty(0, np.int64)
        if F.size and max(-float(np.fmin.reduce(F, axis=None)), float(np.fmax.reduce(F, axis=None))) > 5e3:
            x, y, z = F[:, 0], F[:, 1], F[:, 2]  # (within 5 km per axis, a point lies within 10 km)
            far = np.flatnonzero(np.sqrt(x * x + y * y + z * z) > 1e4)  # np.linalg.norm's sum, in its order
        if far.size:
            raise InputError(f"row {line_of(int(far[0]))}: fixated point farther than 10 km", source=src, field="fx_m")
    else:
        if viewer is None:
            raise InputError("the eye-directions layout needs the user's eye model (--user)", source=src)
        D = X.reshape(-1, 2, 3)
        ok = _rows_finite(X)
        norms = np.linalg.norm(np.where(ok[:, None, None], D, 1.0), axis=-1)
        zero = np.flatnonzero(ok & np.any(norms < 1e-9, axis=1))
        if zero.size:
            raise InputError(f"row {line_of(int(zero[0]))}: a zero gaze direction", source=src, field="left_dx")
        Dn = D / norms[..., None]
        back = np.flatnonzero(ok & np.any(Dn[..., 2] >= 0, axis=1))
        if back.size:
            raise InputError(f"row {line_of(int(back[0]))}: a gaze direction must point forward (dz < 0)",
                             source=src, field="left_dz")
        F = np.full((n, 3), np.nan)
        F[ok] = fixation_from_eye_directions(viewer, Dn[ok])
    return GazeTrace(t, F, codes, source=src, layout=hd.layout)


class _UseReference(Exception):
    """The fast path cannot take (or word a refusal about) this file: the reference parser will."""


def _check_utf8(buf, src: str) -> None:
    import codecs

    dec = codecs.getincrementaldecoder("utf-8")()
    step = 1 << 24
    try:
        for a in range(0, buf.size, step):
            dec.decode(buf.slice(a, min(step, buf.size - a)).to_pybytes())
        dec.decode(b"", final=True)
    except UnicodeDecodeError:
        raise InputError("not a UTF-8 text file", source=src) from None


def _lines_are_short(a: np.ndarray) -> bool:
    """Whether every line of ``a`` (bytes as uint8) is shorter than MAX_LINE_CHARS bytes: each
    aligned span of half that length holds a line break (a line covers no such span whole)."""
    w = MAX_LINE_CHARS // 2
    m = len(a) // w
    if m == 0:
        return True
    spans = a[:m * w].reshape(m, w)
    head = spans[:, :512]  # a trace's line break comes within its first few hundred bytes
    found = ((head == 10) | (head == 13)).any(axis=1)
    for k in np.flatnonzero(~found):
        s = spans[k]
        if not ((s == 10) | (s == 13)).any():
            return False
    return True


class _Lines:
    """Where the body's non-empty lines lie (computed only to word a refusal): the fast path's
    sample ``i`` is the body's ``i``-th non-empty line (pyarrow skips empty ones)."""

    def __init__(self, body, first_line: int, n_rows: int):
        a = np.frombuffer(body, np.uint8)
        nl = np.flatnonzero(a == 10)
        starts = np.r_[0, nl + 1]
        ends = np.r_[nl, len(a)]
        cr = (ends > starts) & (a[np.maximum(ends - 1, 0)] == 13) if len(a) else np.zeros(len(ends), bool)
        ends = ends - cr
        keep = ends > starts
        if int(keep.sum()) != n_rows:
            raise _UseReference  # lone carriage returns: pyarrow's rows are not these lines
        self.body, self.starts, self.ends = body, starts[keep], ends[keep]
        self.lineno = np.flatnonzero(keep) + first_line

    def line_of(self, i: int) -> int:
        return int(self.lineno[i])

    def text(self, i: int) -> str:
        return self.body.slice(int(self.starts[i]), int(self.ends[i] - self.starts[i])).to_pybytes().decode("utf-8")


def _read_fast(src: str, buf, viewer) -> GazeTrace:
    """pyarrow's CSV reader with the column types fixed (float64, dictionary-encoded events), then
    the reference's checks on whole arrays. Refusals are worded by the reference's row parser on
    the offending line; files it does not take raise :class:`_UseReference`."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    a = np.frombuffer(buf, np.uint8)
    start = 3 if a[:3].tobytes() == _BOM else 0
    if len(a) and a.max() >= 0x80:
        _check_utf8(buf, src)
    head = buf.slice(start, min(4 * MAX_LINE_CHARS + 8, len(a) - start)).to_pybytes().decode("utf-8", "ignore")
    first = _LINE_BREAK.split(head, maxsplit=1)[0] if head else ""
    if not first.strip():
        raise _UseReference
    brk = len(first)
    if brk > MAX_LINE_CHARS or brk >= len(head):
        raise _UseReference  # a long header, or a header without a body
    hd = _parse_header(first, src)
    end = start + len(first.encode("utf-8")) + (2 if head[brk:brk + 2] == "\r\n" else 1)
    body = buf.slice(end)
    if not _lines_are_short(a[end:]):
        raise _UseReference
    names = [f"c{k}" for k in range(len(hd.names))]
    types = {names[i]: pa.float64() for i in hd.idx}
    if hd.ev_idx is not None:
        types[names[hd.ev_idx]] = pa.dictionary(pa.int32(), pa.string())
    try:
        tbl = pacsv.read_csv(
            pa.BufferReader(body),
            read_options=pacsv.ReadOptions(column_names=names, block_size=_BLOCK_BYTES),
            convert_options=pacsv.ConvertOptions(column_types=types, include_columns=list(types), null_values=[""],
                                                 strings_can_be_null=True, quoted_strings_can_be_null=True))
    except pa.ArrowInvalid:  # a field that is not a number, a short row, ...: the reference words it
        raise _UseReference from None
    n = tbl.num_rows
    t_col = tbl.column(names[hd.idx[0]])
    if n < 2 or t_col.null_count:  # an empty time: a blank row (skipped) or a refusal
        raise _UseReference
    t = t_col.to_numpy()
    coord_cols = [tbl.column(names[i]) for i in hd.idx[1:]]
    X = np.empty((n, len(coord_cols)))
    for j, c in enumerate(coord_cols):
        X[:, j] = c.to_numpy()  # empty fields become NaN
    bad = ~_rows_finite(X)  # for now: rows with an empty or a non-finite coordinate
    if bad.any():
        gap = None  # rows whose coordinates are all empty: no gaze
        for c in coord_cols:
            e = c.is_null().to_numpy() if c.null_count else np.zeros(n, bool)
            gap = e if gap is None else gap & e
        bad &= ~gap  # some coordinates empty, or one not finite
    else:
        gap = bad.copy()
    if hd.ev_idx is None:
        codes = np.where(gap, _CODE["dropout"], _CODE["fixation"]).astype(np.int8)
    else:
        ev = tbl.column(names[hd.ev_idx]).unify_dictionaries()
        labels = ev.chunk(0).dictionary.to_pylist() if ev.num_chunks else []
        lut = np.array([_CODE.get(s.strip(), _UNKNOWN_EVENT) if s.strip() else _EMPTY_EVENT for s in labels]
                       + [_EMPTY_EVENT], np.int8)  # the last entry: an empty field
        ind = pa.chunked_array([c.indices for c in ev.chunks], pa.int32()).fill_null(len(labels)).to_numpy()
        codes = lut[ind]
        if ev.null_count or lut[:-1].min(initial=0) < 0:  # empty or unknown labels occur
            codes[(codes == _EMPTY_EVENT) & gap] = _CODE["dropout"]
            bad |= codes < 0
    lines = None

    def line_of(i):
        nonlocal lines
        if lines is None:
            lines = _Lines(body, 2, n)
        return lines.line_of(i)

    t_bad = ~np.isfinite(t)
    if bad.any() or t_bad.any():
        # in row order, as the reference: the first row its row parser refuses is the refusal; a
        # non-finite time that parses ('nan') is left to the checks across rows
        for i in np.flatnonzero(bad | t_bad).tolist():
            line_of(i)
            _parse_row(next(csv.reader([lines.text(i)])), lines.line_of(i), hd, src)
            if bad[i]:
                raise _UseReference  # the row parser took a row refused here: the reference decides
    return _finish(src, hd, t, X, codes, line_of, viewer)


def read_trace(path, *, viewer=None) -> GazeTrace:
    """Read a gaze trace CSV in either layout (module docstring); errors name file, row and column.

    ``viewer`` (:class:`arcal.viewer.StereoViewer`, the user's eyes) is needed for the
    ``eye-directions`` layout, whose fixated point depends on the eye model.

    Rows are numbered by their line in the file (the header is row 1). The file is memory-mapped
    (it must not shrink while it is read) and parsed by pyarrow with fixed column types; files
    that reader does not take (a field that is not a number, a short row, an empty time, ...) go
    through a row-by-row parser (Python's csv), which also words every refusal about a single row.
    """
    import pyarrow as pa

    p = _open_trace(path)
    src = str(p)
    buf = pa.py_buffer(_map_trace(p))
    try:
        return _read_fast(src, buf, viewer)
    except _UseReference:
        pass
    try:
        text = buf.to_pybytes().decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError("not a UTF-8 text file", source=src) from None
    del buf
    return _read_reference(src, text, viewer)


def fixation_from_eye_directions(viewer, directions, *, max_distance_m: float = 100.0) -> np.ndarray:
    """Fixated points (n, 3) from each eye's visual-axis direction (n, 2, 3), headset frame.

    Gaze angles from the conventions' visual axis ``(sin th cos tv, -sin tv, -cos th cos tv)``;
    N(theta) from Eq. 2 with the user's eye model; the fixation is the midpoint of the common
    perpendicular of the two visual axes. Axes that do not converge in front (parallel or
    diverging) are taken to fixate ``max_distance_m`` along the mean direction.
    """
    d = np.asarray(directions, float)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    th = np.arctan2(d[..., 0], -d[..., 2])
    tv = np.arctan2(-d[..., 1], np.hypot(d[..., 0], d[..., 2]))
    N = viewer.no_parallax_points_for_gaze_m(np.stack([th, tv], -1))
    p1, p2, u, v = N[:, 0], N[:, 1], d[:, 0], d[:, 1]
    w0 = p1 - p2
    b = np.sum(u * v, -1)
    dd, e = np.sum(u * w0, -1), np.sum(v * w0, -1)
    den = 1.0 - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (b * e - dd) / den
        tt = (e - b * dd) / den
    mid = 0.5 * ((p1 + s[:, None] * u) + (p2 + tt[:, None] * v))
    mean_dir = u + v
    mean_dir /= np.linalg.norm(mean_dir, axis=-1, keepdims=True)
    origin = 0.5 * (p1 + p2)
    far = ~(np.isfinite(s) & np.isfinite(tt) & (s > 0) & (tt > 0)) | (np.linalg.norm(mid - origin, axis=-1) > max_distance_m)
    mid[far] = origin[far] + max_distance_m * mean_dir[far]
    return mid
