"""``sweep list`` / ``status`` / ``cancel`` / ``stop``: a sweep's state from its directory alone, without Ray or MLflow.

What a sweep directory says (:mod:`geoadapt.sweep.tracking.directory`): ``sweep.json`` (its name, metric, mode and
trial count), the run journal (each trial's status: :mod:`geoadapt.sweep.tracking.journal`), ``done/`` (each
finished trial's final metrics) and the driver's lock and outcome (:mod:`geoadapt.sweep.tracking.driver`).

A sweep's status is one of

* ``running``: a live driver holds the lock;
* ``finished``: no driver, and every trial finished or failed;
* ``stopped``: no driver, trials left, and the last one stopped gracefully (``sweep stop --graceful``: its running
  trials finished, none started after);
* ``cancelled``: no driver, trials left, and the last one stopped now on request (``sweep cancel``, ``sweep stop``);
* ``failed``: no driver, and the last one ended on an error;
* ``interrupted``: no driver, trials left (Ctrl-C, SIGTERM, a tracking outage, a killed driver).

Every state but ``running`` and ``finished`` is finished by ``sweep resume``.

A sweep started by code older than the lock has no lock file: it reads as running while its journal or Tune's state
changed within :data:`LEGACY_LIVE_S` (its pid is unknown, so ``cancel`` refuses it).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import time
from pathlib import Path
from typing import Any

from geoadapt.errors import UsageError
from geoadapt.stats import best_by_mode
from geoadapt.sweep.tracking.directory import DEFAULT_ROOT, DONE_DIR, SWEEP_FILE, TUNE_DIR, find_sweep, read_meta
from geoadapt.sweep.tracking.driver import has_lock_file, last_outcome, live_driver, request_stop
from geoadapt.sweep.tracking.journal import RUN_JOURNAL, replay

STATUSES = ("running", "finished", "stopped", "cancelled", "interrupted", "failed")
LEGACY_LIVE_S = 120.0


def _done_records(sweep_dir: Path) -> list[tuple[Path, dict[str, Any]]]:
    """The finished trials' records (``done/``), by file name; one being written, or cut short, is left out (the
    next look sees it)."""
    done = sweep_dir / DONE_DIR
    out = []
    for path in sorted(done.glob("*.json")) if done.is_dir() else ():
        try:
            out.append((path, json.loads(path.read_text())))
        except (OSError, ValueError):
            continue
    return out


def _best(sweep_dir: Path, metric: str, mode: str) -> dict[str, Any] | None:
    found = best_by_mode(_done_records(sweep_dir), lambda pr: (pr[1].get("metrics") or {}).get(metric), mode)
    if found is None:
        return None
    path, record = found
    return {"metric": metric, "value": record["metrics"][metric], "trial": path.stem, "name": record.get("name")}


def _legacy_live(sweep_dir: Path) -> bool:
    """A lock-less sweep whose bookkeeping changed lately (module docstring)."""
    now = time.time()
    for path in (sweep_dir / RUN_JOURNAL, sweep_dir / TUNE_DIR):
        try:
            if now - path.stat().st_mtime < LEGACY_LIVE_S:
                return True
        except OSError:
            continue
    return False


def sweep_status(sweep_dir: str | Path, trials: bool = False) -> dict[str, Any]:
    """One sweep's state (module docstring); with ``trials``, its running trials too."""
    sweep_dir = Path(sweep_dir)
    try:
        meta = read_meta(sweep_dir)
    except (OSError, ValueError) as exc:
        raise UsageError(f"{sweep_dir / SWEEP_FILE}: unreadable sweep record ({exc.__class__.__name__})") from None
    journal = sweep_dir / RUN_JOURNAL
    state = replay(journal) if journal.is_file() else {"trials": {}}
    counts = {"FINISHED": 0, "FAILED": 0, "RUNNING": 0}
    for entry in state["trials"].values():
        counts[entry.get("status")] = counts.get(entry.get("status"), 0) + 1
    total = meta.get("trials")
    driver = live_driver(sweep_dir)
    last = last_outcome(sweep_dir)
    legacy = not has_lock_file(sweep_dir)
    if driver is not None or (legacy and _legacy_live(sweep_dir)):
        status = "running"
    elif total is not None and counts["FINISHED"] + counts["FAILED"] >= total:
        status = "finished"
    elif last is not None and last.get("outcome") in ("failed", "cancelled", "stopped"):
        status = last["outcome"]
    elif total is None and last is not None and last.get("outcome") == "finished":
        status = "finished"
    else:
        status = "interrupted"
    out: dict[str, Any] = {
        "name": meta.get("name", sweep_dir.name), "path": str(sweep_dir), "status": status,
        "done": counts["FINISHED"], "failed": counts["FAILED"], "total": total,
        "best": _best(sweep_dir, meta.get("metric", "eval/success_rate"), meta.get("mode", "max")),
        "pid": (driver or {}).get("pid"), "host": (driver or {}).get("host"),
        "tracking_uri": state.get("tracking_uri", meta.get("tracking_uri")),
    }
    if status == "failed" and last is not None:
        out["error"] = last.get("error")
    if legacy:
        out["note"] = "started by code without a driver lock: running is judged by recent writes"
    if trials:
        live = status == "running"
        out["running_trials"] = [{"trial": key, "name": e.get("name"), "run_id": e.get("run_id"),
                                  "last_step": e.get("last_step")}
                                 for key, e in sorted(state["trials"].items())
                                 if live and e.get("status") == "RUNNING"]
    return out


def list_sweeps(storage: str | Path | None = None) -> list[dict[str, Any]]:
    """Every sweep under ``storage`` (default ``./sweep_runs``), by name; a missing root holds none."""
    root = Path(storage) if storage is not None else Path(DEFAULT_ROOT)
    if root.exists() and not root.is_dir():
        raise UsageError(f"--storage {root}: not a directory")
    dirs = sorted(p for p in root.iterdir() if (p / SWEEP_FILE).is_file()) if root.is_dir() else []
    return [sweep_status(p.resolve()) for p in dirs]


def _fmt_best(best: dict[str, Any] | None) -> str:
    return "-" if best is None else f"{best['metric']} {best['value']:.4g}"


def format_list(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return "no sweeps"
    table = [("NAME", "STATUS", "DONE/TOTAL", "FAILED", "BEST")]
    for r in rows:
        total = "?" if r["total"] is None else str(r["total"])
        table.append((r["name"], r["status"], f"{r['done']}/{total}", str(r["failed"]), _fmt_best(r["best"])))
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip() for row in table)


def format_status(s: dict[str, Any]) -> str:
    total = "?" if s["total"] is None else s["total"]
    lines = [f"sweep {s['name']}: {s['status']}" + (f" (driver pid {s['pid']} on {s['host']})" if s["pid"] else ""),
             f"  path: {s['path']}", f"  trials: {s['done']}/{total} done, {s['failed']} failed",
             f"  best: {_fmt_best(s['best'])}" + (f" (trial {s['best']['trial']})" if s["best"] else ""),
             f"  tracking: {s['tracking_uri']}"]
    if s.get("error"):
        lines.append(f"  error: {s['error']}")
    if s.get("note"):
        lines.append(f"  note: {s['note']}")
    for t in s.get("running_trials", []):
        lines.append(f"  running: {t['trial']} {t['name'] or ''} (step {t['last_step']}, run {t['run_id']})")
    return "\n".join(lines)


def format_cancel(r: dict[str, Any]) -> str:
    """``sweep cancel`` / ``stop``'s result as text (``--json`` prints the mapping)."""
    if r["stopped"]:
        how = f"exited on {r['signal']}" if r["signal"] else "exited once its running trials finished"
        return f"sweep {r['sweep']}: stopped (its driver, pid {r['pid']}, {how}); resume with: {r['resume']}"
    if r["signal"] is None:
        return f"sweep {r['sweep']}: asked its driver (pid {r['pid']}) to stop gracefully (running trials finish, " \
               f"no new trial starts); resume later with: {r['resume']}"
    return f"sweep {r['sweep']}: asked its driver (pid {r['pid']}) to stop with {r['signal']}; resume later with: " \
           f"{r['resume']}"


def cancel_sweep(name_or_path: str | Path, storage: str | Path | None = None, wait_s: float = 0.0
                 ) -> dict[str, Any]:
    """``sweep cancel``: :func:`stop_sweep` now."""
    return stop_sweep(name_or_path, storage, wait_s=wait_s)


def stop_sweep(name_or_path: str | Path, storage: str | Path | None = None, *, graceful: bool = False,
               wait_s: float = 0.0, by: str = "sweep cancel") -> dict[str, Any]:
    """Stop a running sweep, the stop recorded as asked for (``stop.json``): now (SIGINT to its driver, which ends
    its trials, marks their runs killed and exits; the sweep ends ``cancelled``), or ``graceful`` (no signal: the
    driver starts no new trial, lets the running ones finish, then exits; the sweep ends ``stopped``). ``sweep
    resume`` then finishes the sweep. With ``wait_s``, wait up to that long for the driver to exit. A sweep that
    is not running is a :class:`UsageError`; a graceful stop works wherever the sweep directory is shared, a signal
    only on the driver's host."""
    sweep_dir = find_sweep(name_or_path, storage)
    status = sweep_status(sweep_dir)
    if status["status"] != "running":
        raise UsageError(f"sweep {status['name']} is not running ({status['status']}, {status['done']}/"
                         f"{status['total'] if status['total'] is not None else '?'} done); nothing to stop")
    pid, host = status["pid"], status["host"]
    if pid is None:
        raise UsageError(f"sweep {status['name']}: its driver's pid is not recorded (started by older code); "
                         "stop it where it runs (Ctrl-C)")
    if not graceful and host != socket.gethostname():
        raise UsageError(f"sweep {status['name']}: its driver runs on {host} (pid {pid}); cancel it there (or "
                         "`sweep stop --graceful`, which needs no signal)")
    request_stop(sweep_dir, "graceful" if graceful else "now", by)
    if not graceful:
        try:
            os.kill(int(pid), signal.SIGINT)
        except ProcessLookupError:
            raise UsageError(f"sweep {status['name']}: its driver (pid {pid}) has just exited") from None
        except PermissionError:
            raise UsageError(f"sweep {status['name']}: not allowed to signal its driver (pid {pid})") from None
    stopped = False
    deadline = time.monotonic() + wait_s
    while wait_s > 0:
        if live_driver(sweep_dir) is None:
            stopped = True
            break
        if time.monotonic() > deadline:
            break
        time.sleep(0.2)
    return {"sweep": status["name"], "path": str(sweep_dir), "pid": pid, "mode": "graceful" if graceful else "now",
            "signal": None if graceful else "SIGINT", "stopped": stopped,
            "resume": f"geoadapt sweep resume {sweep_dir}"}
