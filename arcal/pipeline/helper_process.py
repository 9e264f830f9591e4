"""A second Python process for work that needs only files and plain arguments: ``arcal demo`` has
its report's calibration-quality plots made there while it scores (the machine's second core).

Not :mod:`multiprocessing`: its ``spawn`` start re-imports the caller's main script in the child,
which runs an unguarded script's work a second time; here the child is ``python -c`` importing
only this module. Calls go over the child's stdin and stdout as length-prefixed pickles (functions
by module and name), answered in order; the child's own printing goes to stderr. A call whose
child has died raises :class:`HelperGone`, and the caller does the work itself.
"""

from __future__ import annotations

import os
import pickle
import struct
import subprocess
import sys

from arcal.errors import ArcalError

__all__ = ["HelperProcess", "HelperGone", "requests_waiting"]

_HEADER = struct.Struct("<Q")
#: How long a caller waits for one answer before it gives the helper up (and does the work itself).
HELPER_TIMEOUT_S = 300.0
#: How long a helper whose answers have ended may take to exit before it is killed.
_EXIT_GRACE_S = 5.0


class HelperGone(ArcalError):
    """The helper process is not there (it could not start, or it died)."""


def _write(stream, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEADER.pack(len(data)))
    stream.write(data)
    stream.flush()


def _read_bytes(stream) -> bytes:
    head = stream.read(_HEADER.size)
    if len(head) < _HEADER.size:
        raise EOFError("the stream ended")
    (n,) = _HEADER.unpack(head)
    data = stream.read(n)
    if len(data) < n:
        raise EOFError("the stream ended inside a message")
    return data


def _read(stream):
    return pickle.loads(_read_bytes(stream))


class _Call:
    """One submitted call: :meth:`result` waits for its answer."""

    def __init__(self, helper: "HelperProcess", index: int):
        self.helper, self.index = helper, index

    def result(self, timeout_s: float = HELPER_TIMEOUT_S):
        return self.helper._result(self.index, timeout_s)


class HelperProcess:
    """``submit(fn, *args)`` runs ``fn(*args)`` in the helper, in submission order. ``warm``: a
    module to import as the helper starts (its imports then overlap the caller's work). Answers
    are drained by a thread as they come (a large answer never blocks the helper) and requests are
    queued by one in the helper (a submission never waits for the helper's current call)."""

    def __init__(self, *, warm: str | None = None):
        import threading

        code = "from arcal.pipeline.helper_process import _serve; _serve(%r)" % (warm,)
        try:
            # -P: not the current folder on the module path (a user's file there would shadow a
            # module the calls need); arcal's own folder instead, where the caller found it
            root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
            path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
            self.proc = subprocess.Popen([sys.executable, "-P", "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         env={**os.environ, "PYTHONPATH": path})
        except OSError as exc:
            raise HelperGone(f"could not start a helper process: {exc}") from None
        self._sent = 0
        self._answers: dict = {}
        self._gone: str | None = None
        self._cv = threading.Condition()
        threading.Thread(target=self._drain, name="arcal-helper-answers", daemon=True).start()

    def _drain(self):
        i = 0
        while True:
            try:
                answer = _read(self.proc.stdout)
            except Exception as exc:  # noqa: BLE001 - any failure to read an answer: the helper is given up
                with self._cv:
                    self._gone = f"{type(exc).__name__}: {exc}"
                    self._cv.notify_all()
                # the stream's end is also how a helper that was closed says goodbye: it closes its
                # answers, then exits; give it that moment before it is killed
                self._reap(kill=True, grace_s=_EXIT_GRACE_S if isinstance(exc, EOFError) else 0.0)
                return
            with self._cv:
                self._answers[i] = answer
                self._cv.notify_all()
            i += 1

    def submit(self, fn, *args) -> _Call:
        try:
            _write(self.proc.stdin, (fn, args))
        except (OSError, ValueError) as exc:  # a closed or broken pipe
            raise HelperGone(f"the helper process is gone ({exc})") from None
        except (TypeError, AttributeError, pickle.PicklingError) as exc:  # what cannot be pickled
            raise HelperGone(f"cannot send this call to the helper ({type(exc).__name__}: {exc})") from None
        self._sent += 1
        return _Call(self, self._sent - 1)

    def _result(self, index: int, timeout_s: float):
        import time

        end = time.monotonic() + timeout_s
        with self._cv:
            while index not in self._answers:
                if self._gone is not None:
                    raise HelperGone(f"the helper process is gone ({self._gone})")
                left = end - time.monotonic()
                if left <= 0:
                    self._reap(kill=True)
                    raise HelperGone(f"the helper process did not answer in {timeout_s:g} s (stopped)")
                self._cv.wait(left)
            ok, value = self._answers.pop(index)
        if not ok:
            raise HelperGone(f"the helper's call failed: {value}")
        return value

    def close(self) -> None:
        """No more calls: the helper exits once it has answered (reaped by a thread, not waited for)."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        self._reap(kill=False)

    def stop(self, timeout_s: float = 5.0) -> None:
        """End the helper now, its calls unanswered, and wait (up to ``timeout_s``) until it has
        gone: for a caller that failed, whose temporary files the helper may still be writing."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.kill()
            self.proc.wait(timeout=timeout_s)
        except (OSError, subprocess.TimeoutExpired):
            pass

    def _reap(self, *, kill: bool, grace_s: float = 0.0) -> None:
        """Collect the helper's exit status in a thread, so that it leaves no zombie. ``kill``: kill
        it at once (``grace_s`` 0), or if it has not exited within ``grace_s`` seconds."""
        import threading

        def kill_it():
            try:
                self.proc.kill()  # a no-op once the helper's exit status is collected
            except OSError:
                pass

        def reap():
            if kill and grace_s > 0:
                try:
                    self.proc.wait(timeout=grace_s)
                except subprocess.TimeoutExpired:
                    kill_it()
            self.proc.wait()

        if kill and grace_s <= 0:  # before this returns: the caller never meets a live helper after
            kill_it()
        try:
            threading.Thread(target=reap, name="arcal-helper-reaper", daemon=True).start()
        except RuntimeError:  # the interpreter is shutting down: no new threads; the OS reaps it
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


_REQUESTS = None  # the helper's queue of calls not yet begun (in the helper process only)


def requests_waiting() -> int:
    """In the helper process: how many calls wait behind the current one (0 elsewhere). Work that
    only prepares for later calls (imports, warm caches) stops when a call is waiting."""
    return 0 if _REQUESTS is None else _REQUESTS.qsize()


def _serve(warm: str | None = None) -> None:  # the helper's main loop
    import queue
    import threading

    import signal

    # Ctrl-C reaches the whole process group: the caller unwinds and stops this process; here it
    # would only print a traceback from whatever call was running
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    proto_out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything the called code prints goes to stderr, not into the answers
    sys.stdout = sys.stderr
    proto_in = sys.stdin.buffer
    global _REQUESTS
    requests: queue.Queue = queue.Queue()
    _REQUESTS = requests

    def take():  # requests are read as they come: the caller never waits on a full pipe
        while True:
            try:
                requests.put(_read_bytes(proto_in))
            except (OSError, EOFError):
                requests.put(None)
                return

    threading.Thread(target=take, daemon=True).start()
    if warm:
        import importlib

        importlib.import_module(warm)
    while (req := requests.get()) is not None:
        try:
            fn, args = pickle.loads(req)  # a function this process cannot import fails here, answered
            answer = (True, fn(*args))
        except Exception as exc:  # noqa: BLE001 - reported to the caller, who does the work itself
            answer = (False, f"{type(exc).__name__}: {exc}")
        _write(proto_out, answer)
    proto_out.close()
    os._exit(0)  # nothing to tear down that matters: skip the interpreter's exit (0.2 s with matplotlib)
