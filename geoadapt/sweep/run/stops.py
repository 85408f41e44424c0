"""How a sweep's driver stops: Ctrl-C (SIGINT), SIGTERM, ``sweep cancel`` / ``sweep stop [--graceful]``, at any
moment of its life, always leaving the sweep resumable.

From the moment it holds the sweep's lock the driver catches SIGINT and SIGTERM itself (:class:`StopControl`).
A signal never raises in the middle of a step: it is recorded, and the driver acts on it at the next point where
stopping leaves nothing half-done: between its phases (the MLflow parent run, Ray's start, the shared actors, the
Tuner), and inside Tune's loop at every step (:class:`StopCallback` hands it to Tune's own graceful stop, which
saves the experiment state and leaves the running trials for ``sweep resume``). Closing the books (runs left
RUNNING marked KILLED, the parent run's status and summary) runs with signals held back, so a stop there is a
no-op. A second signal outside the books' closing stops the driver at once (as a SIGKILL would, the sweep stays
resumable).

``sweep cancel`` and ``sweep stop`` write the request (``stop.json``, :func:`~geoadapt.sweep.tracking.driver.
request_stop`) before they signal the driver, so the driver can tell a cancellation (asked for) from an
interruption (a signal). A graceful request sends no signal: the scheduler's gate
(:class:`~geoadapt.sweep.run.scheduler.Gate`) starts no new trial, and once no trial runs the driver stops; the
sweep then ends ``stopped`` (resumable as a cancelled one is, but no trial was cut short).

Ray's and Tune's own messages (their stop warning, a ``Tuner.restore`` hint that is not this project's resume
command, metrics they cannot fetch) are hidden unless ``--verbose`` (:func:`quiet_ray`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ray.tune import Callback

from geoadapt.sweep.tracking.driver import CANCEL_SIGNAL_ENV, STOP_FILE, clear_stop_request, stop_request

#: Tune's handler for its graceful stop (SIGUSR1, and SIGINT unless disabled), by its function's name.
TUNE_HANDLER = "signal_interrupt_tune_run"
_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: The loggers whose messages only ``--verbose`` shows.
RAY_LOGGERS = ("ray", "ray.tune", "ray.train", "ray.air", "ray.data")


class StopRequested(Exception):
    """Raised by :meth:`StopControl.check` between the driver's phases when a stop was asked for."""


def quiet_ray(verbose: bool) -> None:
    """Ray's and Tune's log records reach the user only with ``verbose`` (their errors included: the driver says
    itself how the sweep ended). Called after ``ray.init``, which sets Ray's logging level again."""
    if verbose:
        return
    for name in RAY_LOGGERS:
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


class StopControl:
    """``with StopControl(sweep_dir) as stops: ...``: the driver's handling of stops (module docstring)."""

    def __init__(self, sweep_dir: str | Path, announce: bool = True) -> None:
        self.sweep_dir = Path(sweep_dir)
        self.announce = announce
        self.signal_name: str | None = None
        self.signals = 0
        self._held = 0  # depth of sections where signals wait (closing the books)
        self._saved: dict[int, Any] = {}
        self._graceful_said = False

    # -- installing -----------------------------------------------------------------------------------------------
    def __enter__(self) -> StopControl:
        clear_stop_request(self.sweep_dir)  # an earlier driver's request is not this one's
        # Tune's own SIGINT handler would be the only one while its loop runs: this one hands stops to it instead
        os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = "1"
        if threading.current_thread() is threading.main_thread():
            self._saved[signal.SIGUSR1] = signal.getsignal(signal.SIGUSR1)  # Tune's, while its loop runs
            for sig in _SIGNALS:
                self._saved[sig] = signal.signal(sig, self._on_signal)
        return self

    def reinstall(self) -> None:
        """Catch SIGINT and SIGTERM again: Ray's core worker installs its own SIGTERM handler (in C++, unseen by
        ``signal.getsignal``) when ``ray.init`` connects, which would end the driver with a stack dump."""
        if self._saved:
            for sig in _SIGNALS:
                signal.signal(sig, self._on_signal)

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._saved.items():
            signal.signal(sig, handler)
        self._saved.clear()

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.signals += 1
        self.signal_name = self.signal_name or signal.Signals(signum).name
        if self.signals == 1 and self.announce:
            what = "cancel asked" if self.cancelled else f"{signal.Signals(signum).name} received"
            os.write(2, f"geoadapt sweep: {what}: stopping (the sweep stays resumable)\n".encode())
        if self.signals > 1 and not self._held:
            raise KeyboardInterrupt  # asked twice: at once

    # -- what was asked -------------------------------------------------------------------------------------------
    @property
    def request(self) -> dict[str, Any] | None:
        return stop_request(self.sweep_dir) if (self.sweep_dir / STOP_FILE).exists() else None

    @property
    def cancelled(self) -> bool:
        """A stop asked for by a command (``sweep cancel``, ``sweep stop``, a submitted sweep's ``cancel``), not by
        a signal alone."""
        by_job = self.signal_name is not None and os.environ.get(CANCEL_SIGNAL_ENV) == self.signal_name
        return by_job or self.request is not None

    def now(self) -> bool:
        """An immediate stop is asked for (a signal, or a request to stop now)."""
        if self.signals:
            return True
        request = self.request
        return request is not None and request.get("mode") == "now"

    def graceful(self) -> bool:
        request = self.request
        graceful = request is not None and request.get("mode") == "graceful"
        if graceful and not self._graceful_said and self.announce:
            self._graceful_said = True
            os.write(2, b"geoadapt sweep: graceful stop asked: running trials finish, no new trial starts\n")
        return graceful

    def check(self, trials_running: bool = False) -> None:
        """Between phases: raise :class:`StopRequested` if the sweep is to stop (a graceful stop too, while no
        trial runs)."""
        if self.now() or (not trials_running and self.graceful()):
            raise StopRequested()

    def outcome(self) -> str:
        """``stopped`` if a graceful stop was asked for and nothing stopped the driver sooner, ``cancelled`` if a
        command asked for an immediate stop, else ``interrupted``."""
        request = self.request
        if request is not None and request.get("mode") == "graceful" and not self.signals:
            return "stopped"
        return "cancelled" if self.cancelled else "interrupted"

    @contextlib.contextmanager
    def held(self) -> Iterator[None]:
        """Signals are recorded, never raised, inside this block (the books' closing)."""
        self._held += 1
        try:
            yield
        finally:
            self._held -= 1


class StopCallback(Callback):
    """Inside Tune's loop, at every step: an immediate stop goes to Tune's graceful stop; a graceful one waits for
    the running trials to end first. Tune pickles its callbacks: a restored copy is given the resuming driver's
    :class:`StopControl` with :meth:`attach`."""

    def __init__(self, stops: StopControl | None = None) -> None:
        self.stops = stops
        self.asked = False

    def __getstate__(self) -> dict:
        return {}

    def __setstate__(self, state: dict) -> None:
        self.stops, self.asked = None, False

    def attach(self, stops: StopControl) -> None:
        self.stops, self.asked = stops, False

    def on_step_end(self, iteration: int, trials: list, **info: Any) -> None:
        stops = self.stops
        if stops is None or self.asked:
            return
        running = any(t.status == "RUNNING" for t in trials)
        if stops.now() or (stops.graceful() and not running):
            handler = signal.getsignal(signal.SIGUSR1)
            if getattr(handler, "__name__", "") == TUNE_HANDLER:
                self.asked = True
                handler(signal.SIGUSR1, None)  # Tune's graceful stop: state saved, running trials left

    on_step_begin = on_step_end

