"""The tracking callback's own thread: every MLflow write of a sweep (and the run journal and outbox behind it)
happens here, off Tune's event loop, which only enqueues work (:meth:`TrackerThread.submit`) and goes on.

Jobs run one at a time, in the order they were submitted, so the tracker (:class:`~.mlflow_runs.SweepTracker`)
sees the same calls in the same order as when the callback made them itself: its journal, its outbox (with the
outbox file while the server is away) and its exactly-once run creation work as before. Between jobs, and every
``tick_s`` while there are none, ``tick`` runs (the callback's: send the metric rows buffered longest, retry what
the outbox holds). A job that raises does not stop the thread: the first such error is kept (:attr:`error`) for
the callback to raise on Tune's thread, where Tune sees it as it saw the callback's own errors before.

:meth:`drain` waits (bounded) until every job submitted before it has run; :meth:`stop` drains and ends the thread.
``busy_s`` is the time spent in jobs and ticks (what ``geoadapt bench sweep --spec`` reports beside the hooks').
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import Any

_STOP, _BARRIER = object(), object()


class TrackerThread:
    """A single worker thread running submitted jobs in order (module docstring)."""

    def __init__(self, tick: Callable[[], None] = lambda: None, tick_s: float = 0.25, name: str = "geoadapt-tracking"
                 ) -> None:
        self.tick, self.tick_s, self.name = tick, tick_s, name
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.error: BaseException | None = None
        self.busy_s = 0.0
        self.jobs = 0
        self.by_job: dict[str, float] = {}  # seconds by job (its function's name; "tick" for the ticks)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def submit(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        """Run ``fn(*args, **kwargs)`` on the thread after every job submitted before it (the thread starts now if
        it is not running)."""
        with self._lock:
            if not self.alive:
                self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
                self._thread.start()
        self._jobs.put((fn, args, kwargs))

    def drain(self, timeout_s: float) -> bool:
        """Wait until every job submitted so far has run (True), or ``timeout_s`` has passed (False)."""
        if not self.alive:
            return self._jobs.empty()
        done = threading.Event()
        self._jobs.put((_BARRIER, (done,), {}))
        return done.wait(timeout_s)

    def stop(self, timeout_s: float) -> bool:
        """Drain, then end the thread; False if the jobs did not all run within ``timeout_s``."""
        if not self.alive:
            return self._jobs.empty()
        self._jobs.put((_STOP, (), {}))
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            return False
        self._thread = None
        return True

    def raise_error(self) -> None:
        """Raise (once) the first error a job raised."""
        error, self.error = self.error, None
        if error is not None:
            raise error

    def _run(self) -> None:
        while True:
            try:
                fn, args, kwargs = self._jobs.get(timeout=self.tick_s)
            except queue.Empty:
                fn = None
            if fn is _STOP:
                return
            if fn is _BARRIER:  # a drain waiting for the jobs before it
                args[0].set()
                continue
            start = time.perf_counter()
            try:
                if fn is not None:
                    fn(*args, **kwargs)
                    self.jobs += 1
                    self._count(getattr(fn, "__name__", "job"), start)
                tick = time.perf_counter()
                self.tick()
                self._count("tick", tick)
            except BaseException as exc:  # kept for Tune's thread (module docstring)
                if self.error is None:
                    self.error = exc
            finally:
                self.busy_s += time.perf_counter() - start

    def _count(self, name: str, start: float) -> None:
        self.by_job[name] = self.by_job.get(name, 0.0) + time.perf_counter() - start
