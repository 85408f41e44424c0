"""Which process drives a sweep, read from its directory alone (no Ray, no MLflow).

A driver (``sweep run`` / ``sweep resume``) holds an exclusive ``flock`` on ``<sweep>/driver.lock`` for as long as it
runs, with its pid, host and start time written in the file. The kernel releases the lock when the process ends,
however it ends (SIGKILL included), so "the lock is held" is "a driver is alive": a reader that can take a shared
lock knows that none is. The file descriptor is not inherited by the driver's children (Python opens files
non-inheritable), so an orphaned Ray process never keeps a dead driver's lock. A driver that ends writes its
outcome (finished, stopped, cancelled, interrupted, failed) to ``driver.json``; a SIGKILLed one writes nothing, and
the sweep reads as interrupted. Two drivers of one sweep cannot run at once: the second one's lock fails first.

A stop asked for from outside (``sweep cancel``, ``sweep stop [--graceful]``) is written to ``stop.json`` before
the driver is signalled (:func:`request_stop`): the driver reads it to tell a cancellation from an interruption,
and a graceful stop (no new trial starts, running trials finish) from an immediate one. A driver that starts
removes the request an earlier one left.
"""

from __future__ import annotations

import fcntl
import json
import os
import signal
import socket
import threading
import time
from pathlib import Path
from typing import Any

from geoadapt.errors import UsageError
from geoadapt.files import atomic_write

LOCK_FILE = "driver.lock"
DRIVER_FILE = "driver.json"
STOP_FILE = "stop.json"
STOP_MODES = ("now", "graceful")
#: Names the signal that, for this driver, is a cancellation (a submitted sweep's job is stopped by Ray's jobs API
#: with it, from a machine that cannot write the sweep's stop request).
CANCEL_SIGNAL_ENV = "GEOADAPT_CANCEL_SIGNAL"


def request_stop(sweep_dir: str | Path, mode: str, by: str) -> dict[str, Any]:
    """Ask the sweep's driver to stop (``mode`` ``now`` or ``graceful``), as ``by`` (the command) asks; a graceful
    request does not weaken an immediate one already made."""
    if mode not in STOP_MODES:
        raise ValueError(f"stop mode {mode!r}: one of {', '.join(STOP_MODES)}")
    earlier = stop_request(sweep_dir)
    if earlier is not None and earlier.get("mode") == "now":
        mode = "now"
    request = {"mode": mode, "by": by, "at": time.time(), "pid": os.getpid()}
    atomic_write(Path(sweep_dir) / STOP_FILE, json.dumps(request))
    return request


def stop_request(sweep_dir: str | Path) -> dict[str, Any] | None:
    """The stop asked of the sweep's driver (``mode``, ``by``, ``at``), or None."""
    try:
        request = json.loads((Path(sweep_dir) / STOP_FILE).read_text())
    except (OSError, ValueError):
        return None
    return request if isinstance(request, dict) and request.get("mode") in STOP_MODES else None


def clear_stop_request(sweep_dir: str | Path) -> None:
    (Path(sweep_dir) / STOP_FILE).unlink(missing_ok=True)


def _read_lock(fd: int) -> dict[str, Any]:
    os.lseek(fd, 0, os.SEEK_SET)
    raw = os.read(fd, 65536)
    try:
        info = json.loads(raw.decode()) if raw.strip() else {}
    except (UnicodeDecodeError, json.JSONDecodeError):
        info = {}
    return info if isinstance(info, dict) else {}


def live_driver(sweep_dir: str | Path) -> dict[str, Any] | None:
    """The live driver's record (``pid``, ``host``, ``started``, ``command``), or None when no driver holds the
    lock. A driver that has just taken the lock may not have written its record yet: the record is then read
    again for up to 0.5 s, else ``{}`` is returned (alive, pid unknown)."""
    path = Path(sweep_dir) / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            deadline = time.monotonic() + 0.5
            info = _read_lock(fd)
            while "pid" not in info and time.monotonic() < deadline:
                time.sleep(0.02)
                info = _read_lock(fd)
            return info
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def has_lock_file(sweep_dir: str | Path) -> bool:
    """Whether a driver of this code has ever run the sweep (older drivers held no lock)."""
    return (Path(sweep_dir) / LOCK_FILE).is_file()


def last_outcome(sweep_dir: str | Path) -> dict[str, Any] | None:
    """The last driver's ``driver.json`` (``outcome``, ``pid``, ``started``, ``ended``, ``error``), if it wrote one."""
    path = Path(sweep_dir) / DRIVER_FILE
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


class DriverLock:
    """``with DriverLock(sweep_dir, "run") as lock: ...; lock.finish("finished")``: the running driver's claim on a
    sweep (module docstring). Leaving the block by KeyboardInterrupt records ``interrupted``, by another exception
    (a :class:`UsageError` aside: nothing ran) ``failed``."""

    def __init__(self, sweep_dir: str | Path, command: str) -> None:
        self.sweep_dir = Path(sweep_dir)
        self.command = command
        self.fd: int | None = None
        self.info: dict[str, Any] = {}
        self.outcome: str | None = None
        self._sigint = None

    def __enter__(self) -> DriverLock:
        self.sweep_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.sweep_dir / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            info = _read_lock(fd)
            os.close(fd)
            raise UsageError(f"{self.sweep_dir}: sweep is running (driver pid {info.get('pid', '?')} on "
                             f"{info.get('host', '?')}); stop it with `geoadapt sweep cancel {self.sweep_dir}` "
                             "first") from None
        self.fd = fd
        # `sweep cancel` is a SIGINT: a driver started in the background by a shell inherits SIGINT ignored, and
        # would never see it (Tune installs its own handler only once its loop starts)
        self._sigint = None
        if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
            self._sigint = signal.signal(signal.SIGINT, signal.default_int_handler)
        self.info = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.time(),
                     "command": self.command}
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, json.dumps(self.info).encode())
        return self

    def finish(self, outcome: str, error: str | None = None) -> None:
        """Record how this driver ended (``finished``, ``stopped``, ``cancelled``, ``interrupted`` or ``failed``)."""
        self.outcome = outcome
        if self.sweep_dir.is_dir():  # a run that failed before anything was recorded removes its directory
            atomic_write(self.sweep_dir / DRIVER_FILE, json.dumps({**self.info, "outcome": outcome,
                                                                   "ended": time.time(), "error": error}))

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if self.outcome is None and exc_type is not None:
                if issubclass(exc_type, KeyboardInterrupt):
                    self.finish("interrupted")
                elif not issubclass(exc_type, UsageError):
                    first = str(exc).strip().splitlines()[0] if str(exc).strip() else exc_type.__name__
                    self.finish("failed", f"{exc_type.__name__}: {first}"[:500])
        finally:
            if self._sigint is not None:
                signal.signal(signal.SIGINT, self._sigint)
                self._sigint = None
            if self.fd is not None:
                fcntl.flock(self.fd, fcntl.LOCK_UN)
                os.close(self.fd)
                self.fd = None
