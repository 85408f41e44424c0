"""The sweep's own records, without Ray or MLflow: the trial report's one encoding in Tune's metric dict, the
append-only trial -> run journal (replayed after a killed driver), the progress line's ETA, and a resume ending the
runs of trials Tune restored as ended."""

from __future__ import annotations

import math
import sys

import pytest

from geoadapt.sweep.tracking.mlflow_runs import RUN_JOURNAL, SweepTracker, read_run_map
from geoadapt.sweep.tracking.report import TrialReport

pytestmark = pytest.mark.exact


def test_trial_report_round_trips_through_tune_scalars():
    report = TrialReport(step=3, metrics={"eval/success_rate": 0.25, "train/loss": math.inf}, done=True,
                         info={"chosen_base": 2, "diverged": False, "note": "x"},
                         seeds={"0": {"eval/success_rate": 0.5}, "1": {"eval/success_rate": 0.0}})
    tune_dict = report.to_tune()
    assert all(isinstance(v, int | float | str) for v in tune_dict.values())  # Tune carries scalars only
    assert tune_dict["eval/success_rate"] == 0.25  # the searcher and the scheduler read metrics at the top
    # what Tune adds to a result is not a metric of the trial
    back = TrialReport.from_tune({**tune_dict, "training_iteration": 4, "time_total_s": 1.0, "config/t/key": 7})
    assert back == report
    step = TrialReport(step=1, metrics={"train/loss": 0.5}, seeds={"0": {"train/loss": 0.5}})
    assert TrialReport.from_tune(step.to_tune()) == step
    assert TrialReport.from_tune({"training_iteration": 2}).step == 2


def _journal(tmp_path) -> SweepTracker:
    tracker = SweepTracker(tmp_path, "sqlite:///nowhere.db", "exp")
    tracker._note(experiment_id="1")
    tracker._note(parent_run_id="p")
    tracker._note("t0", run_id="r0", name="a", status="RUNNING", last_step=-1)
    tracker._note("t0", 0, run_id="s0", seed=5, status="RUNNING", last_step=-1)
    tracker._note("t0", last_step=4)
    tracker._note("t0", 0, status="FINISHED")
    tracker._note("t1", run_id="r1", name="b", status="RUNNING", last_step=-1)
    tracker._note("t0", status="FINISHED")
    return tracker


def test_run_journal_replays_to_the_same_map(tmp_path):
    tracker = _journal(tmp_path)
    replayed = read_run_map(tmp_path)
    assert replayed == tracker.state
    assert replayed["trials"]["t0"] == {"run_id": "r0", "name": "a", "status": "FINISHED", "last_step": 4,
                                        "seeds": {"0": {"run_id": "s0", "seed": 5, "status": "FINISHED",
                                                        "last_step": -1}}}
    assert (replayed["parent_run_id"], replayed["experiment_id"], replayed["tracking_uri"]) == (
        "p", "1", "sqlite:///nowhere.db")
    # appended, never rewritten: one line per change plus the sweep's own fields
    assert len((tmp_path / RUN_JOURNAL).read_text().splitlines()) == 9
    assert SweepTracker(tmp_path).state == tracker.state  # a new driver (resume) reads the same map


def test_run_journal_drops_a_line_cut_short_by_a_killed_driver(tmp_path):
    tracker = _journal(tmp_path)
    with open(tmp_path / RUN_JOURNAL, "a") as f:
        f.write('{"trial": "t2", "run_id": "r2", "na')  # the driver died mid-write
    assert read_run_map(tmp_path) == tracker.state
    with pytest.raises(Exception, match="line 2"):
        (tmp_path / RUN_JOURNAL).write_text('{"tracking_uri": "u", "trials": {}}\n{bad\n{"parent_run_id": "p"}\n')
        read_run_map(tmp_path)


def test_progress_line_shows_an_eta_and_counts_what_the_journal_counts(capsys, monkeypatch):
    """With 2 of 10 trials done 30 s after this driver started (none done then), 8 are left at 15 s each; a trial
    Tune marked TERMINATED when a stop ended it (its run not finished in the journal) is neither done nor best."""
    from types import SimpleNamespace

    from geoadapt.sweep.spec.model import Objective
    from geoadapt.sweep.spec.plan import Plan
    from geoadapt.sweep.tracking.callback import TrackingCallback, format_eta

    class T:
        def __init__(self, status, key, value=None):
            self.status, self.key = status, key
            self.last_result = {"eval/success_rate": value} if value is not None else {}

    monkeypatch.setattr(sys.stderr, "isatty", lambda: False)
    cb = TrackingCallback("unused", Objective(), Plan(total=10), progress=True)
    journal = {"trials": {}}
    cb._tracker = SimpleNamespace(state=journal)
    monkeypatch.setattr(cb, "key", lambda trial: trial.key)
    cb._print([T("RUNNING", "a"), T("PENDING", "b")], force=True, now=100.0)
    journal["trials"] = {"a": {"status": "FINISHED"}, "b": {"status": "FINISHED"}, "d": {"status": "RUNNING"}}
    cb._print([T("TERMINATED", "a", 0.5), T("TERMINATED", "b", 0.75), T("RUNNING", "c"),
               T("TERMINATED", "d", 0.9)], force=True, now=130.0)
    cb._print([T("TERMINATED", "a", 0.5), T("TERMINATED", "b", 0.75), T("RUNNING", "c"),
               T("TERMINATED", "d", 0.9)], force=True, now=131.0)  # the same line again: not printed twice
    lines = capsys.readouterr().err.splitlines()
    assert lines[0].endswith("ETA -")
    assert lines[1] == "sweep: 2/10 done, 1 running, 0 failed, best eval/success_rate 0.75, ETA 2m00s"
    assert len(lines) == 2
    assert format_eta(3725) == "1h02m"


class _Tracker:
    """Records what an MlflowWriter hands the tracker."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, list, int | None]] = []

    def log_steps(self, key, rows, seed=None):
        self.calls.append((key, list(rows), seed))
        return len(rows)

    def pump(self):  # the tracking thread retries the outbox between jobs: nothing is queued here
        return True


def test_mlflow_writer_is_a_sink_writer_that_batches_until_flushed():
    from geoadapt.metrics import MetricsSink, MetricsWriter
    from geoadapt.sweep.tracking.mlflow_runs import MlflowWriter

    tracker = _Tracker()
    writer = MlflowWriter(tracker, "k1", seed=2)
    assert isinstance(writer, MetricsWriter)
    sink = MetricsSink([writer])
    sink({"train/loss": 0.5, "eval/success_rate": 1}, 3)
    sink({"train/loss": 0.25}, 4)
    assert tracker.calls == [] and len(writer) == 3  # nothing written before the flush: one batch
    writer.flush()
    assert tracker.calls == [("k1", [("train/loss", 0.5, 3), ("eval/success_rate", 1.0, 3), ("train/loss", 0.25, 4)],
                              2)]
    sink.close()  # nothing left: no empty batch
    assert len(tracker.calls) == 1


def test_a_seed_finishing_first_checkpoints_without_claiming_a_step(tmp_path):
    """A seed group whose seed 0 is done before seed 1 reported step 0: the checkpoint it reports is marked, so the
    tracking callback logs no row at step 0 for it and the aggregated step-0 row that follows is logged in full
    (the run journal's last step would otherwise skip it)."""
    import threading
    from types import SimpleNamespace

    from geoadapt.sweep.run.group import SeedGroup
    from geoadapt.sweep.spec.model import Objective

    seed0_done = threading.Event()

    def trial_fn(cfg, report=None, artifacts_dir=None):
        if cfg["seed"] == 1:
            seed0_done.wait(10)
            report({"train/loss": 1.0}, 0)
        return SimpleNamespace(metrics={"eval/success_rate": float(cfg["seed"])}, info={})

    reports = []

    def record(report, checkpoint):
        reports.append((report, checkpoint))
        if report.checkpoint_only:
            seed0_done.set()

    objective = Objective(metric="eval/success_rate", mode="max", metric_reduction="last", seeds_per_trial=2,
                          aggregate="mean", seed_runs=True)
    state = {"seeds": {}, "infos": {}, "rows": {}, "emitted": -1}
    SeedGroup({"seed": 0}, "k", objective, trial_fn, {}, (), state, tmp_path, record).run()
    marker, row = reports[0][0], reports[1][0]
    assert marker.checkpoint_only and reports[0][1] and marker.step == 0
    assert TrialReport.from_tune(marker.to_tune()).checkpoint_only  # survives Tune's result dict
    assert not row.checkpoint_only and row.step == 0 and row.metrics["train/loss"] == 1.0


def test_coalesced_rows_reach_the_callback_each_with_its_step(monkeypatch):
    """Without a scheduler a trial sends its iteration rows in batches (each ``tune.report`` waits on the driver):
    rows in between ride in the next report, through Tune's scalars, and the tracking callback logs every row at
    its own step, its seeds' rows too; a checkpoint or the final report first sends what is pending."""
    from types import SimpleNamespace

    from geoadapt.sweep.run import trainable
    from geoadapt.sweep.tracking.callback import TrackingCallback

    now = [0.0]
    monkeypatch.setattr(trainable.time, "monotonic", lambda: now[0])
    sent = []
    coalesced = trainable.Coalesced(lambda report, checkpoint: sent.append((report, checkpoint)), interval=0.5)
    rows = [TrialReport(step=s, metrics={"train/loss": 1.0 / (s + 1)}, seeds={"0": {"train/loss": float(s)}})
            for s in range(5)]
    for row, t in zip(rows, (0.0, 0.2, 0.4, 0.6, 0.8), strict=True):
        now[0] = t
        coalesced(row)
    assert [(r.step, len(r.earlier)) for r, _ in sent] == [(0, 0), (3, 2)]  # 0 at once; 1-3 at 0.6 s; 4 pending
    final = TrialReport(step=4, metrics={"eval/success_rate": 1.0}, done=True)
    coalesced(final, True)
    assert [(r.step, len(r.earlier), c) for r, c in sent[2:]] == [(4, 0, False), (4, 0, True)]
    assert [r.step for report, _ in sent[:3] for r in report.rows()] == [0, 1, 2, 3, 4]

    tracker = _Tracker()
    tracker.trial = lambda key: {"seeds": [0]}
    callback = TrackingCallback.__new__(TrackingCallback)
    callback._init_runtime()
    callback._tracker, callback.key = tracker, lambda trial: "k"
    for report, _ in sent[:3]:
        callback.on_trial_result(0, [], SimpleNamespace(), TrialReport.from_tune(report.to_tune()).to_tune())
    callback.flush()
    logged = {seed: [(m, v, s) for _, batch, sd in tracker.calls if sd == seed for m, v, s in batch]
              for seed in (None, 0)}
    assert logged[None] == [("train/loss", 1.0 / (s + 1), s) for s in range(5)]
    assert logged[0] == [("train/loss", float(s), s) for s in range(5)]


class _EndingTracker:
    """Records the runs a callback ends (and the seeds' ends it asks for); its journal is ``state``."""

    def __init__(self, trials: dict) -> None:
        self.state = {"trials": trials}
        self.ended: dict[str, tuple] = {}

    def end_seeds(self, key, status, finals):
        pass

    def end_trial(self, key, status, metrics=None, artifacts_dir=None, tags=None):
        self.ended[key] = (status, metrics, tags)

    def pump(self):
        return True


def test_a_resume_ends_the_runs_of_trials_tune_restored_as_ended(tmp_path):
    """At the resuming driver's first step: a trial Tune restored TERMINATED whose run the journal has not ended is
    ended from its ``done/`` record (read, not rewritten), else as stopped early; one whose run was never opened is
    opened first; ended runs and trials Tune will run again are left alone; later steps look no more."""
    from types import SimpleNamespace

    from geoadapt.sweep.tracking.callback import TrackingCallback
    from geoadapt.sweep.tracking.directory import done_path, write_done

    for key, value in (("a", 0.75), ("d", 0.5)):
        write_done(tmp_path, key, {"metrics": {"eval/success_rate": value}, "info": {"chosen_base": 1}})
    written = {k: done_path(tmp_path, k).stat().st_mtime_ns for k in "ad"}
    tracker = _EndingTracker({"a": {"status": "RUNNING"}, "b": {"status": "KILLED"}, "c": {"status": "FINISHED"},
                              "e": {"status": "RUNNING"}})
    callback = TrackingCallback.__new__(TrackingCallback)
    callback._init_runtime()
    callback.sweep_dir, callback._tracker, callback.key = str(tmp_path), tracker, lambda trial: trial.trial_id
    callback.entry = lambda trial: trial.trial_id
    opened = []
    callback._open_run = lambda entry, key, trial_id: (opened.append(key), tracker.state["trials"].update(
        {key: {"status": "RUNNING"}}))

    def trial(key, status, result):
        return SimpleNamespace(trial_id=key, status=status, last_result=result, checkpoint=None,
                               run_metadata=SimpleNamespace(num_failures=0))

    stopped = TrialReport(step=3, metrics={"train/loss": 0.5}).to_tune()
    trials = [trial("a", "TERMINATED", {}), trial("b", "TERMINATED", stopped), trial("c", "TERMINATED", {}),
              trial("d", "TERMINATED", {}), trial("e", "RUNNING", {})]
    callback.on_step_begin(0, trials)
    callback.flush()
    assert opened == ["d"]
    assert sorted(tracker.ended) == ["a", "b", "d"]
    status, metrics, tags = tracker.ended["a"]
    assert (status, metrics) == ("FINISHED", {"eval/success_rate": 0.75}) and tags["geoadapt.info.chosen_base"] == "1"
    assert tracker.ended["d"][1] == {"eval/success_rate": 0.5}
    status, metrics, tags = tracker.ended["b"]
    assert (status, metrics, tags["geoadapt.early_stopped"]) == ("FINISHED", {"train/loss": 0.5}, "true")
    assert {k: done_path(tmp_path, k).stat().st_mtime_ns for k in "ad"} == written
    assert not done_path(tmp_path, "b").exists()
    tracker.ended.clear()
    callback.on_step_begin(1, [trial("b", "TERMINATED", stopped)])
    callback.flush()
    assert tracker.ended == {}
    assert callback.worker.stop(10.0)
