"""The tracker's outbox without a server: a fake MLflow client that fails N times (refused, or after applying the
write, as a lost answer), the order of writes, the backoff, the queue on disk for the next driver, what counts as
an outage, and exactly one run per trial when a creation's answer is lost."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest
import requests
from mlflow.exceptions import MlflowException, RestException

from geoadapt.mlflow.tags import CREATE_TOKEN
from geoadapt.sweep.tracking.mlflow_runs import SweepTracker
from geoadapt.sweep.tracking.outbox import OUTBOX_FILE, Outbox, is_outage

pytestmark = pytest.mark.exact


def _refused() -> MlflowException:
    """What MLflow's REST client raises for a refused connection (an MlflowException wrapping requests' error)."""
    try:
        raise requests.exceptions.ConnectionError("[Errno 111] Connection refused")
    except requests.exceptions.ConnectionError as e:
        try:
            raise MlflowException(f"API request to http://127.0.0.1:1/api failed with exception {e}")
        except MlflowException as wrapped:
            return wrapped


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class FlakySend:
    """Records what was sent; the next ``fail`` calls raise ``exc``."""

    def __init__(self, fail: int = 0, exc: Exception | None = None) -> None:
        self.fail, self.exc, self.sent, self.calls = fail, exc or _refused(), [], 0

    def __call__(self, op: dict) -> None:
        self.calls += 1
        if self.fail > 0:
            self.fail -= 1
            raise self.exc
        self.sent.append(op["n"])


def test_what_counts_as_an_outage():
    assert is_outage(_refused())
    assert is_outage(requests.exceptions.ReadTimeout("read timed out"))
    assert is_outage(ConnectionResetError(104, "reset"))
    # the server killed in the middle of its answer: MLflow raises its "API request ... failed" over the broken read
    try:
        try:
            raise requests.exceptions.ChunkedEncodingError("Connection broken: IncompleteRead(0 bytes read)")
        except requests.exceptions.ChunkedEncodingError as e:
            raise MlflowException(f"API request to http://127.0.0.1:1/api/2.0/mlflow/runs/log-batch failed with "
                                  f"exception {e}") from e
    except MlflowException as wrapped:
        assert is_outage(wrapped)
    assert is_outage(RestException({"error_code": "TEMPORARILY_UNAVAILABLE", "message": "503"}))
    assert is_outage(RestException({"error_code": "INTERNAL_ERROR", "message": "boom"}))
    assert not is_outage(RestException({"error_code": "INVALID_PARAMETER_VALUE", "message": "bad param"}))
    assert not is_outage(RestException({"error_code": "RESOURCE_DOES_NOT_EXIST", "message": "no run"}))
    bad_gateway = SimpleNamespace(status_code=502)
    assert is_outage(requests.exceptions.HTTPError("502", response=bad_gateway))
    assert not is_outage(requests.exceptions.HTTPError("404", response=SimpleNamespace(status_code=404)))
    # an HTTP answer that was no MLflow error: MLflow maps its status; a local error is never an outage
    assert is_outage(MlflowException("API request to endpoint /x failed with error code 502 != 200",
                                      error_code="TEMPORARILY_UNAVAILABLE"))
    assert not is_outage(MlflowException("(sqlite3.OperationalError) no such table: runs"))
    assert not is_outage(ValueError("bad"))


def test_queued_in_order_with_capped_backoff_then_all_sent(tmp_path):
    clock, send = Clock(), FlakySend(fail=6)
    box = Outbox(tmp_path / OUTBOX_FILE, send, base_s=1.0, max_s=4.0, clock=clock)
    assert not box.put({"n": 0})  # refused: queued, and so is everything behind it
    for n in range(1, 4):
        assert not box.put({"n": n})
    assert len(box) == 4 and send.calls == 1  # a queued op waits its turn, it is not tried out of order
    assert (tmp_path / OUTBOX_FILE).is_file()
    waits = []
    while send.fail:
        before = send.calls
        assert not box.pump()  # before the backoff is over: nothing is tried
        assert send.calls == before
        waits.append(box.next_try - clock.t)
        clock.t = box.next_try
        box.pump()
    assert waits == [1.0, 2.0, 4.0, 4.0, 4.0]  # doubling, capped at max_s
    assert box.outage_s == pytest.approx(15.0)
    clock.t = box.next_try
    assert box.pump()
    assert send.sent == [0, 1, 2, 3] and len(box) == 0 and box.outage_s == 0
    assert not (tmp_path / OUTBOX_FILE).exists()  # an empty outbox leaves no file
    assert box.put({"n": 4}) and send.sent[-1] == 4  # the server is back: sent at once


def test_a_validation_error_is_raised_not_queued(tmp_path):
    invalid = RestException({"error_code": "INVALID_PARAMETER_VALUE", "message": "bad"})
    box = Outbox(tmp_path / OUTBOX_FILE, FlakySend(fail=1, exc=invalid), clock=Clock())
    with pytest.raises(RestException):
        box.put({"n": 0})
    assert len(box) == 0 and not (tmp_path / OUTBOX_FILE).exists()
    # queued behind an outage, then refused as invalid: dropped (acknowledged on disk) and raised
    send = FlakySend(fail=1)
    box = Outbox(tmp_path / OUTBOX_FILE, send, clock=Clock())
    box.put({"n": 0})
    box.put({"n": 1})
    send.fail, send.exc = 1, invalid
    with pytest.raises(RestException):
        box.pump(force=True)
    assert [op["n"] for _, op in box.queue] == [1]
    assert [op["n"] for _, op in Outbox(tmp_path / OUTBOX_FILE, send).queue] == [1]


def test_the_queue_survives_the_driver(tmp_path):
    clock, send = Clock(), FlakySend(fail=100)
    box = Outbox(tmp_path / OUTBOX_FILE, send, clock=clock)
    for n in range(5):
        box.put({"n": n})
    send.fail = 0
    clock.t += 10
    assert box.pump(budget_s=0.0) is False  # the budget stops it after one send
    assert send.sent == [0]
    with open(tmp_path / OUTBOX_FILE, "a") as f:
        f.write('{"seq": 99, "op": {"n"')  # the driver died mid-write
    clock.t += 20
    later = Outbox(tmp_path / OUTBOX_FILE, FlakySend(fail=1), clock=clock)
    assert [op["n"] for _, op in later.queue] == [1, 2, 3, 4]
    assert all(op["tried"] for _, op in later.queue)  # the earlier driver may have sent them
    assert later.outage_s == 0  # the server answered before the driver stopped
    later.pump(force=True)  # fails: a new outage, recorded for the next driver
    assert Outbox(tmp_path / OUTBOX_FILE, send, clock=clock).outage_s == 0
    clock.t += 7
    assert Outbox(tmp_path / OUTBOX_FILE, send, clock=clock).outage_s == pytest.approx(7)


def test_settle_waits_for_the_server_or_gives_up_at_the_limit(tmp_path):
    clock = Clock()

    def sleep(s: float) -> None:
        clock.t += s

    box = Outbox(tmp_path / OUTBOX_FILE, FlakySend(fail=3), clock=clock)
    box.put({"n": 0})
    assert box.settle(limit_s=60, sleep=sleep) and len(box) == 0
    box = Outbox(tmp_path / OUTBOX_FILE, FlakySend(fail=1000), max_s=5, clock=clock)
    box.put({"n": 0})
    assert not box.settle(limit_s=30, sleep=sleep)
    assert 30 <= box.outage_s < 31 and len(box) == 1


# -- the tracker through the outbox, with a fake MLflow ----------------------------------------------------------
class FakeMlflow:
    """An in-memory MLflow behind a flaky network: ``down`` refuses every call; ``lose`` applies the next ``lose``
    writes and then raises as if their answers were lost."""

    def __init__(self) -> None:
        self.runs: dict[str, dict] = {}
        self.down = False
        self.lose = 0
        self.calls: list[str] = []
        self.experiment_tags: dict[str, str] = {}

    def _net(self, name: str) -> None:
        self.calls.append(name)
        if self.down:
            raise _refused()

    def _lost(self) -> None:
        if self.lose:
            self.lose -= 1
            raise requests.exceptions.ReadTimeout("read timed out")

    def get_experiment_by_name(self, name):
        self._net("get_experiment_by_name")
        return SimpleNamespace(experiment_id="1", tags=self.experiment_tags)

    def set_experiment_tag(self, experiment_id, key, value):
        self._net("set_experiment_tag")
        self.experiment_tags[key] = value

    def create_run(self, experiment_id, start_time=None, tags=None, run_name=None):
        self._net("create_run")
        run_id = f"run{len(self.runs)}"
        self.runs[run_id] = {"tags": dict(tags), "name": run_name, "status": "RUNNING", "metrics": [], "params": {}}
        self._lost()
        return SimpleNamespace(info=SimpleNamespace(run_id=run_id))

    def search_runs(self, experiment_ids, filter_string, run_view_type=None, max_results=None):
        self._net("search_runs")
        token = filter_string.split("= '")[1].rstrip("'")
        return [SimpleNamespace(info=SimpleNamespace(run_id=r)) for r, run in self.runs.items()
                if run["tags"].get(CREATE_TOKEN) == token][:max_results]

    def log_batch(self, run_id, metrics=(), params=(), tags=()):
        self._net("log_batch")
        run = self.runs[run_id]
        for m in metrics:  # MLflow keeps one row per (key, timestamp, step, value)
            if (m.key, m.timestamp, m.step, m.value) not in run["metrics"]:
                run["metrics"].append((m.key, m.timestamp, m.step, m.value))
        run["params"].update({p.key: p.value for p in params})
        run["tags"].update({t.key: t.value for t in tags})
        self._lost()

    def set_terminated(self, run_id, status=None, end_time=None):
        self._net("set_terminated")
        self.runs[run_id]["status"] = status

    def update_run(self, run_id, status=None):
        self._net("update_run")
        self.runs[run_id]["status"] = status

    def set_tag(self, run_id, key, value):
        self._net("set_tag")
        self.runs[run_id]["tags"][key] = value

    def log_text(self, run_id, text, path):
        self._net("log_text")
        self.runs[run_id]["tags"]["text:" + path] = text


def _tracker(sweep_dir, fake: FakeMlflow) -> SweepTracker:
    tracker = SweepTracker(sweep_dir, "http://127.0.0.1:1", "exp", retry_max_s=0.1)
    tracker._client = fake
    return tracker


def _runs_by_role(fake: FakeMlflow, role: str) -> list[dict]:
    return [r for r in fake.runs.values() if r["tags"].get("geoadapt.role") == role]


def test_an_outage_mid_sweep_loses_nothing_and_makes_one_run_per_trial(tmp_path):
    fake = FakeMlflow()
    tracker = _tracker(tmp_path, fake)
    parent = tracker.start_sweep("s", "name: s\n", "h", {"a": 1})
    assert parent == "run0" and tracker.pending == 0
    tracker.start_trial("t0", "trial-0", {"x": 1})
    tracker.log_steps("t0", [("train/loss", 1.0, 0)])
    fake.down = True  # the server goes away
    tracker.log_steps("t0", [("train/loss", 0.5, 1)])
    assert tracker.start_trial("t1", "trial-1", {"x": 2}) is None  # its creation is queued
    tracker.log_steps("t1", [("train/loss", 2.0, 0)])
    tracker.start_seeds("t1", [7, 8], {"x": 2})
    tracker.log_steps("t1", [("train/loss", 2.5, 0)], seed=1)
    tracker.end_seeds("t1", "FINISHED", {"0": {"eval/success_rate": 0.5}, "1": {"eval/success_rate": 1.0}})
    tracker.end_trial("t0", "FINISHED", {"eval/success_rate": 0.25}, tags={"geoadapt.retries": "0"})
    tracker.end_trial("t1", "FINISHED", {"eval/success_rate": 0.75})
    assert tracker.pending > 5 and (tmp_path / OUTBOX_FILE).is_file()
    assert tracker.trial("t1")["status"] == "FINISHED" and "run_id" not in tracker.trial("t1")
    fake.down, fake.lose = False, 1  # back, but the first answer (t0's metrics) is lost
    tracker.outbox.next_try = 0
    assert not tracker.pump(budget_s=10)
    tracker.outbox.next_try = 0
    assert tracker.pump(budget_s=10) and not (tmp_path / OUTBOX_FILE).exists()
    trials, seeds = _runs_by_role(fake, "trial"), _runs_by_role(fake, "seed")
    assert len(trials) == 2 and len(seeds) == 2 and len(_runs_by_role(fake, "sweep")) == 1
    assert all(r["status"] == "FINISHED" for r in trials + seeds)
    t0 = fake.runs[tracker.trial("t0")["run_id"]]
    assert sorted((k, s, v) for k, _, s, v in t0["metrics"]) == [("eval/success_rate", 1, 0.25),
                                                                 ("train/loss", 0, 1.0), ("train/loss", 1, 0.5)]
    t1 = fake.runs[tracker.trial("t1")["run_id"]]
    assert t1["tags"]["mlflow.parentRunId"] == parent and t1["params"] == {"x": "2", "run_config": "{\"x\":2}"}
    for index, seed in enumerate((7, 8)):
        run = fake.runs[tracker.trial("t1")["seeds"][str(index)]["run_id"]]
        assert run["tags"]["mlflow.parentRunId"] == tracker.trial("t1")["run_id"]
        assert run["tags"]["geoadapt.sweep_run_id"] == parent
        assert run["params"]["group_run_id"] == tracker.trial("t1")["run_id"] and run["params"]["seed"] == str(seed)
    assert [m[0] for m in fake.runs[tracker.trial("t1")["seeds"]["1"]["run_id"]]["metrics"]] == [
        "train/loss", "eval/success_rate"]


def test_a_creation_whose_answer_was_lost_is_found_by_its_token(tmp_path):
    fake = FakeMlflow()
    tracker = _tracker(tmp_path, fake)
    tracker.start_sweep("s", "name: s\n", "h", {})
    fake.lose = 1  # MLflow creates the trial's run; the driver never hears of it
    tracker.start_trial("t0", "trial-0", {"x": 1})
    assert tracker.pending == 2  # the creation and its params stay queued
    tracker.outbox.next_try = 0
    assert tracker.pump()
    assert len(_runs_by_role(fake, "trial")) == 1
    assert fake.calls.count("search_runs") == 1 and fake.calls.count("create_run") == 2  # sweep + trial


def test_a_stopped_driver_leaves_its_queue_to_the_resume(tmp_path):
    fake = FakeMlflow()
    tracker = _tracker(tmp_path, fake)
    tracker.start_sweep("s", "name: s\n", "h", {})
    tracker.start_trial("t0", "trial-0", {"x": 1})
    fake.down = True
    tracker.log_steps("t0", [("train/loss", 1.0, 0), ("train/loss", 0.5, 1)])
    tracker.start_trial("t1", "trial-1", {"x": 2})
    tracker.kill_running()
    tracker.end_sweep("KILLED")
    queued = [json.loads(x)["op"]["op"] for x in (tmp_path / OUTBOX_FILE).read_text().splitlines() if '"op"' in x]
    assert queued == ["log_batch", "create_run", "log_batch", "set_terminated", "set_terminated", "set_terminated"]
    # the next driver, with the server back: the old queue first, then its own writes
    fake.down = False
    resumed = _tracker(tmp_path, fake)
    assert resumed.pending == 6 and resumed.pump(budget_s=10)
    resumed.start_sweep("s", "name: s\n", "h", {})
    resumed.start_trial("t1", "trial-1", {"x": 2})
    resumed.end_trial("t1", "FINISHED", {"eval/success_rate": 1.0})
    assert len(_runs_by_role(fake, "trial")) == 2
    assert fake.runs[resumed.trial("t1")["run_id"]]["status"] == "FINISHED"
    assert [m[2] for m in fake.runs[resumed.trial("t0")["run_id"]]["metrics"]] == [0, 1]
    assert fake.runs[resumed.trial("t0")["run_id"]]["status"] == "KILLED"
