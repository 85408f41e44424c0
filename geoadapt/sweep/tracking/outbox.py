"""The tracker's ordered outbox: every MLflow write of a sweep goes through it, so that a tracking server that is
away does not stop the sweep.

An operation (a JSON-able dict, executed by the tracker) is sent at once while the outbox is empty. When a send
fails with an error of the outage kind (:func:`is_outage`: connection refused or reset, a timeout, a 5xx answer;
not a 4xx validation error, which is raised as before), the operation stays queued, and so does every later
one behind it: one global FIFO, so the order of a run's writes (and of the runs' creations before their writes)
is the order they were made in. The queue is retried with capped exponential backoff whenever :meth:`Outbox.pump`
is called (the tracking callback's thread calls it between its jobs: :mod:`.worker`), and ``outage_s`` says how
long the server has been away (wall clock, recorded in the file too, so that a later driver counts from the same
moment), for the sweep's ``tracking.outage_limit_s``.

While anything is queued the queue is also on disk (``outbox.jsonl`` in the sweep directory: a line per queued
operation with its sequence number, a line per acknowledged one), so a driver that stops (or is killed) during
an outage leaves its unsent writes to the next driver: ``sweep resume`` sends them first, in order. The file is
removed once the queue is empty; a sweep whose server never went away never writes it. An operation may be sent
twice (its answer lost, or the driver killed after the server applied it and before the acknowledgement was
written): every operation the tracker queues is safe to repeat (metrics carry their timestamps, so a repeated
batch is a duplicate MLflow ignores; a run's creation is looked up by its write-ahead token first once a send
of it may have reached the server).
"""

from __future__ import annotations

import json
import os
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from geoadapt.sweep.tracking.journal import json_lines

OUTBOX_FILE = "outbox.jsonl"
#: MLflow's HTTP settings in the driver: one attempt, a short timeout, so a server that is away fails fast into
#: the outbox (which retries) instead of blocking the Tune loop in MLflow's own retries. A value the user set wins.
DRIVER_HTTP_ENV = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "0", "MLFLOW_HTTP_REQUEST_TIMEOUT": "10"}


def is_outage(exc: BaseException) -> bool:
    """True for a failure that says the tracking server is unreachable or unwell (retry later), False for one that
    says the request itself is wrong (a 4xx answer, a bad argument, a local bug): follows the exception's chain,
    since MLflow wraps the transport's errors in its own."""
    import http.client

    import requests
    import urllib3
    from mlflow.exceptions import MlflowException, RestException

    # the server went away: refused, timed out, or the connection broken in the middle of its answer
    broken = (requests.exceptions.ConnectionError, requests.exceptions.Timeout,
              requests.exceptions.ChunkedEncodingError, urllib3.exceptions.ProtocolError, http.client.IncompleteRead,
              ConnectionError, TimeoutError)

    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, requests.exceptions.HTTPError):
            status = getattr(e.response, "status_code", None)
            return status is not None and status >= 500
        if isinstance(e, broken):
            return True
        if isinstance(e, RestException):  # the server answered with an MLflow error
            return e.get_http_status_code() >= 500
        if isinstance(e, MlflowException) and str(e.message).startswith("API request to"):
            if e.__cause__ is None and e.__context__ is None:  # an HTTP answer that was no MLflow error
                return e.get_http_status_code() >= 500
        e = e.__cause__ or e.__context__
    return False


class Outbox:
    """An ordered queue of tracker operations (module docstring). ``send(op)`` performs one; ``path`` is where the
    queue lives while it is not empty. ``base_s`` doubles at each failed attempt up to ``max_s``."""

    def __init__(self, path: str | Path, send: Callable[[dict[str, Any]], None], base_s: float = 1.0,
                 max_s: float = 15.0, clock: Callable[[], float] = time.time) -> None:
        self.path = Path(path)
        self.send = send
        self.base_s, self.max_s, self.clock = base_s, max_s, clock
        self.queue: deque[tuple[int, dict[str, Any]]] = deque()
        self.seq = 0
        self.failures = 0  # consecutive failed attempts
        self.next_try = 0.0
        self.down_since: float | None = None  # clock time of the first failure of the current outage
        self.last_error: str = ""
        self.sent = 0  # operations sent after being queued (this driver)
        self._load()

    # -- the file -------------------------------------------------------------------------------------------
    def _load(self) -> None:
        if not self.path.is_file():
            return
        ops: dict[int, dict[str, Any]] = {}
        for record in json_lines(drop_cut_line(self.path), self.path, "tracking outbox record"):
            if "down_since" in record:  # when the outage began (wall clock), None once the server answered again
                self.down_since = record["down_since"]
            elif "ack" in record:
                ops.pop(record["ack"], None)
            else:
                ops[record["seq"]] = {**record["op"], "tried": True}  # a previous driver may have sent it
            self.seq = max(self.seq, record.get("seq", record.get("ack", 0)))
        self.queue.extend(sorted(ops.items()))
        if not self.queue:
            self.down_since = None
            self.path.unlink(missing_ok=True)

    def _append(self, record: dict[str, Any]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(record, sort_keys=True) + "\n")

    # -- the queue ------------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.queue)

    @property
    def outage_s(self) -> float:
        """Seconds since the current outage began (0 while the server answers)."""
        return 0.0 if self.down_since is None else self.clock() - self.down_since

    def put(self, op: dict[str, Any]) -> bool:
        """Send ``op`` now if nothing is queued before it, else queue it (on disk too); True if it was sent."""
        if not self.queue:
            try:
                self.send(op)
                return True
            except Exception as exc:
                if not is_outage(exc):
                    raise
                self._failed(exc)
                op = {**op, "tried": True}
        self.seq += 1
        self.queue.append((self.seq, op))
        self._append({"seq": self.seq, "op": op})
        return False

    def pump(self, budget_s: float = 1.0, force: bool = False) -> bool:
        """Send queued operations in order, if the backoff allows (``force``: now), for at most ``budget_s``; True
        if the queue is empty. An outage-kind failure keeps the operation at the head and backs off; any other
        failure drops it (acknowledged, so no later driver repeats it) and is raised."""
        if not self.queue:
            return True
        now = self.clock()
        if not force and now < self.next_try:
            return False
        deadline = now + budget_s
        while self.queue:
            seq, op = self.queue[0]
            try:
                self.send(op)
            except Exception as exc:
                if is_outage(exc):
                    self.queue[0] = (seq, {**op, "tried": True})
                    self._failed(exc)
                    return False
                self.queue.popleft()
                self._ack(seq)
                raise
            self.queue.popleft()
            self.sent += 1
            self._ack(seq)
            if self.clock() >= deadline and self.queue:
                break
        if self.queue and self.down_since is not None:
            self._append({"down_since": None})
        self.failures, self.down_since, self.next_try = 0, None, 0.0
        return not self.queue

    def _ack(self, seq: int) -> None:
        if self.queue:
            self._append({"ack": seq})
        else:
            self.path.unlink(missing_ok=True)

    def _failed(self, exc: BaseException) -> None:
        now = self.clock()
        if self.down_since is None:
            self.down_since = now
            self._append({"down_since": now})  # a later driver counts the outage from here
        self.failures += 1
        self.next_try = now + min(self.max_s, self.base_s * 2 ** (self.failures - 1))
        text = str(exc).strip()
        self.last_error = text.splitlines()[0][:300] if text else exc.__class__.__name__

    def settle(self, limit_s: float, sleep: Callable[[float], None] = time.sleep) -> bool:
        """Block until the queue is empty (True) or the outage has lasted ``limit_s`` (False)."""
        while not self.pump(budget_s=60.0):
            if self.outage_s >= limit_s:
                return False
            sleep(max(0.05, min(self.next_try - self.clock(), limit_s - self.outage_s, 1.0)))
        return True


def drop_cut_line(path: Path) -> str:
    """The text of an append-only JSON-lines file, with a last line cut short by a killed writer removed from the
    file too (the next append would otherwise run on from it); returns the whole lines."""
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[:text.rfind("\n") + 1]
        with open(path, "r+", encoding="utf-8") as f:
            f.truncate(len(text.encode()))
    return text


def driver_http_env(environ: dict[str, str] | os._Environ = os.environ) -> dict[str, str]:
    """Set :data:`DRIVER_HTTP_ENV` in the driver's environment where the user has not; return what each variable
    was before (``""``: unset), so that processes the driver starts can be given their own values back."""
    before = {}
    for key, value in DRIVER_HTTP_ENV.items():
        before[key] = environ.get(key, "")
        environ.setdefault(key, value)
    return before
