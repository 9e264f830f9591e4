"""The one worker thread beside a loop of renders.

OpenGL stays on one thread per process (:mod:`rendering.context`); the station simulation and the
rendered scorer hand each render's remaining CPU work (OpenCV and zlib, which release the GIL) to
one worker thread while the next image renders, and take the results in order. Where a process's
one thread is already the unit of parallelism - a sweep's Dask workers, one single-threaded worker
per core - the environment says ``ARCAL_RENDER_WORKER=0`` and the work runs inline, in the same
order, with the same results (:func:`arcal.pipeline.sweep.worker_environ`).
"""

from __future__ import annotations

import os
from concurrent.futures import Future, ThreadPoolExecutor

__all__ = ["render_worker", "RENDER_WORKER_ENV"]

#: the environment variable: "0" runs the work inline
RENDER_WORKER_ENV = "ARCAL_RENDER_WORKER"


class _Inline:
    """An executor that runs each call at once (its future is done when ``submit`` returns)."""

    def submit(self, fn, *args, **kwargs) -> Future:
        fut = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except Exception as exc:  # noqa: BLE001 - raised again by fut.result(), as from a thread
            fut.set_exception(exc)
        return fut

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.shutdown()


def render_worker(name: str):
    """A context manager: an executor of one thread named ``arcal-<name>`` (``submit`` -> future),
    or the inline one where ``ARCAL_RENDER_WORKER=0``."""
    if os.environ.get(RENDER_WORKER_ENV, "1").strip() == "0":
        return _Inline()
    return ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"arcal-{name}")
