"""Real sweeps on the session's two-CPU Ray (127.0.0.1) tracked in a real ``mlflow server`` or the embedded store:
one parent and exactly one child run per trial with params, metrics and artifacts; Optuna TPE with a conditional
space; retries, a failed trial, a diverged trial; driver SIGKILL and Ctrl-C then resume; the base-policy actor
loading its store once. Trials are tiny (100 demo timesteps, 2 iterations, 4 evaluation episodes)."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import ray
from faults import FaultPlan
from mlflow.tracking import MlflowClient

from geoadapt.sweep.run.runner import resume_sweep, run_sweep
from geoadapt.sweep.spec import load_spec
from geoadapt.sweep.tracking.directory import DONE_DIR
from geoadapt.sweep.tracking.mlflow_runs import read_run_map
from geoadapt.trial import TrialConfig

pytestmark = pytest.mark.integration

TINY = "fixed: {demo_timesteps: 100, iterations: 2, eval_episodes: 4}\n"
GRID = """\
space:
  target_class: {grid: [obs_align, hard_switch]}
  optimiser: {grid: [cem, sgd]}
  optim.population: {grid: [8], when: {optimiser: cem}}
  epsilon: {grid: [0.2], when: {target_class: hard_switch}}
"""


def _spec(tmp_path: Path, name: str, body: str, store: Path) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(f"name: {name}\nbase_policies: {store}\n{body}")
    return path


def _children(client: MlflowClient, parent_id: str) -> list:
    exp = client.get_run(parent_id).info.experiment_id
    return client.search_runs([exp], f"tags.`mlflow.parentRunId` = '{parent_id}'", max_results=1000)


def _sweep_parents(client: MlflowClient, experiment: str) -> list:
    exp = client.get_experiment_by_name(experiment)
    return client.search_runs([exp.experiment_id], "tags.`geoadapt.role` = 'sweep'")


def _base_loads(ray, store: Path) -> int:
    from geoadapt.sweep.run.actors import BASE_ACTOR, NAMESPACE, store_key

    stats = ray.get(ray.get_actor(BASE_ACTOR, namespace=NAMESPACE).stats.remote())
    return stats["loads"].get(store_key(str(store)), 0)


def test_grid_sweep_end_to_end_against_mlflow_server(tmp_path, ray_local, mlflow_server, sweep_store):
    spec_path = _spec(tmp_path, "e2e", TINY + GRID + "tracking: {experiment: e2e-server}\n", sweep_store)
    outcome = run_sweep(load_spec(spec_path), tracking_uri=mlflow_server, storage=tmp_path / "runs", progress=False)
    assert outcome.total == 4 and outcome.finished == 4 and outcome.failed == 0 and not outcome.interrupted

    client = MlflowClient(mlflow_server)
    parents = _sweep_parents(client, "e2e-server")
    assert len(parents) == 1
    parent = parents[0]
    assert parent.info.status == "FINISHED" and parent.info.run_id == outcome.parent_run_id
    assert parent.data.tags["geoadapt.spec_hash"] == load_spec(spec_path).hash
    assert parent.data.tags["geoadapt.code_version"]
    assert [a.path for a in client.list_artifacts(parent.info.run_id)] == ["spec.yaml"]
    assert parent.data.metrics["sweep/trials_finished"] == 4

    children = _children(client, parent.info.run_id)
    assert len(children) == 4
    assert len({c.data.tags["geoadapt.trial_key"] for c in children}) == 4
    pairs = set()
    for child in children:
        assert child.info.status == "FINISHED"
        params = child.data.params
        # every config field is a param (optim and adapter as their entries: optim.X, the flat class fields)
        assert set(TrialConfig.model_fields) - {"optim", "adapter"} <= set(params)
        assert params["base_policies"] == str(sweep_store)
        pairs.add((params["target_class"], params["optimiser"]))
        assert (params["epsilon"] == "0.2") == (params["target_class"] == "hard_switch")
        assert params["optim.population"] == "8" if params["optimiser"] == "cem" else "optim.population" not in params
        assert child.info.run_name.startswith(f"{params['target_class']}-{params['optimiser']}")
        metrics = child.data.metrics
        for key in ("eval/success_rate", "eval/mean_return", "train/loss", "data/demo_timesteps", "time/wall_s"):
            assert key in metrics, key
        assert metrics["data/demo_timesteps"] == 100
        history = client.get_metric_history(child.info.run_id, "train/loss")
        assert len({m.step for m in history}) >= 2  # per-iteration values with their steps
        arts = {a.path for a in client.list_artifacts(child.info.run_id)}
        assert {"adapter.npz", "config.json", "episode.gif", "model.json"} <= arts and "model" not in arts
        assert len(child.outputs.model_outputs) == 1  # the adapter, as the run's LoggedModel
        (demo_input,) = child.inputs.dataset_inputs  # the demo set, as an mlflow.data input
        assert demo_input.dataset.name == "demos" and json.loads(demo_input.dataset.profile)["features_shape"] == [
            100, 8]
        assert [(t.key, t.value) for t in demo_input.tags] == [("mlflow.data.context", "training")]
        assert child.info.artifact_uri.startswith("mlflow-artifacts:")  # proxied through the server
        assert child.data.tags["geoadapt.info.chosen_base"]  # the trial used the actor's bases
    assert pairs == {("obs_align", "cem"), ("obs_align", "sgd"), ("hard_switch", "cem"), ("hard_switch", "sgd")}
    local = client.download_artifacts(children[0].info.run_id, "config.json", str(tmp_path))
    assert json.loads(Path(local).read_text())["config"]["demo_timesteps"] == 100

    run_map = read_run_map(outcome.sweep_dir)
    assert {e["run_id"] for e in run_map["trials"].values()} == {c.info.run_id for c in children}
    models = client.search_logged_models([parent.info.experiment_id])  # one per trial, its metrics linked
    assert sorted(m.source_run_id for m in models) == sorted(c.info.run_id for c in children)
    by_run = {c.info.run_id: c for c in children}
    for m in models:
        linked = {x.key: x.value for x in m.metrics}
        assert linked["eval/success_rate"] == by_run[m.source_run_id].data.metrics["eval/success_rate"]
    # four trials in two worker processes, and the store was read from disk once, by the actor
    assert _base_loads(ray_local, sweep_store) == 1
    _register_and_drive(outcome, children, mlflow_server, tmp_path)


def _register_and_drive(outcome, children, uri, tmp_path):
    """``sweep best --register``: the winners become versions of a registered model, the best aliased
    ``champion``; a second registration adds no version; each version loads with ``mlflow.pyfunc.load_model``,
    acts inside the action box and drives as the trial did."""
    import mlflow.pyfunc
    from test_rollout_cli import PyfuncActor

    from geoadapt.cli import main
    from geoadapt.evaluation import evaluate
    from geoadapt.tasks import get_task

    def register() -> list[dict]:
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            assert main(["sweep", "best", str(outcome.sweep_dir), "--top", "2", "--register", "e2e-adapter"]) == 0
        return json.loads(out.getvalue())["registered"]

    rows = register()
    assert [r["version"] for r in rows] == [1, 2] and [r["rank"] for r in rows] == [1, 2]
    assert all(r["new"] for r in rows) and rows[0]["alias_uri"] == "models:/e2e-adapter@champion"
    again = register()
    assert [(r["version"], r["new"]) for r in again] == [(1, False), (2, False)]
    registry = MlflowClient(uri, registry_uri=uri)
    assert len(registry.search_model_versions("name = 'e2e-adapter'")) == 2
    champion = registry.get_model_version_by_alias("e2e-adapter", "champion")
    assert champion.version == "1" and champion.run_id == rows[0]["run_id"] and "Rank 1" in champion.description
    by_run = {c.info.run_id: c for c in children}
    low, high = (np.asarray(b) for b in get_task("cargoal").action_bounds)
    mlflow.set_tracking_uri(uri)
    try:
        for row, model_uri in ((rows[0], "models:/e2e-adapter@champion"), (rows[1], rows[1]["uri"])):
            trial = by_run[row["run_id"]]
            assert row["value"] == trial.data.metrics["eval/success_rate"]
            model = mlflow.pyfunc.load_model(model_uri)
            goal = model.unwrap_python_model().loaded.config.goal
            actor = _Recording(PyfuncActor(model))
            scores = evaluate(actor, goal, episodes=int(trial.data.metrics["eval/episodes"]), seed=10_000)
            assert scores["eval/success_rate"] == trial.data.metrics["eval/success_rate"]
            assert scores["eval/mean_return"] == pytest.approx(trial.data.metrics["eval/mean_return"], rel=1e-5)
            actions = np.concatenate(actor.actions)
            assert ((actions >= low) & (actions <= high)).all()  # every action inside the box
    finally:
        mlflow.set_tracking_uri(None)


class _Recording:
    """An actor that records every action it gives."""

    def __init__(self, actor):
        self.actor, self.actions = actor, []

    def act(self, obs):
        action = self.actor.act(obs)
        self.actions.append(np.asarray(action))
        return action

    def reset(self, mask):
        self.actor.reset(mask)


def test_optuna_tpe_conditional_space_on_embedded_store(tmp_path, ray_local, sweep_store, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    body = TINY + """\
space:
  target_class: {choice: [obs_align, hard_switch, scratch]}
  optimiser: {choice: [cem, sgd]}
  optim.population: {grid: [8], when: {optimiser: cem}}
  epsilon: {uniform: [0.0, 0.5], when: {target_class: hard_switch}}
search: {algorithm: tpe, num_samples: 4, seed: 3}
metric: eval/mean_return
"""
    outcome = run_sweep(load_spec(_spec(tmp_path, "tpe", body, sweep_store)), progress=False)
    assert outcome.finished == 4 and not outcome.interrupted
    assert outcome.tracking_uri == f"sqlite:///{tmp_path.resolve() / 'mlflow.db'}"  # the embedded default
    assert outcome.sweep_dir == (tmp_path / "sweep_runs" / "tpe").resolve()
    client = MlflowClient(outcome.tracking_uri)
    assert len(_sweep_parents(client, "tpe")) == 1
    children = _children(client, outcome.parent_run_id)
    assert len(children) == 4
    for child in children:
        p = child.data.params
        assert (p["target_class"], p["optimiser"]) != ("scratch", "cem")  # a pair that does not apply never runs
        assert (p["epsilon"] != "None") == (p["target_class"] == "hard_switch")
        if p["epsilon"] != "None":
            assert 0.0 <= float(p["epsilon"]) <= 0.5
        assert "eval/mean_return" in child.data.metrics
    assert outcome.best is not None and outcome.best["metric"] == "eval/mean_return"
    assert _base_loads(ray_local, sweep_store) == 1


def test_retries_failure_and_divergence(tmp_path, ray_local, mlflow_server, sweep_store):
    """obs_align+sgd raises once, hard_switch+sgd loses its worker once: both retried and finished;
    obs_align+cem raises every time (a real overflow): recorded failed; hard_switch+cem diverges (NaN)."""
    body = TINY + GRID + """\
  optim.init_std: {grid: [1.0e+200], when: {optimiser: cem, target_class: obs_align}}
failure: {max_retries: 1}
tracking: {experiment: faults}
"""
    markers = str(tmp_path / "markers")
    faults = (FaultPlan({"target_class": "obs_align", "optimiser": "sgd"}, markers, mode="raise"),
              FaultPlan({"target_class": "hard_switch", "optimiser": "sgd"}, markers, mode="exit"),
              FaultPlan({"target_class": "hard_switch", "optimiser": "cem"}, markers, mode="nan"))
    outcome = run_sweep(load_spec(_spec(tmp_path, "faults", body, sweep_store)), tracking_uri=mlflow_server,
                        storage=tmp_path / "runs", faults=faults, progress=False)
    assert outcome.total == 4 and outcome.finished == 3 and outcome.failed == 1 and not outcome.interrupted
    client = MlflowClient(mlflow_server)
    children = _children(client, outcome.parent_run_id)
    assert len(children) == 4  # one run per trial across retries
    by_pair = {(c.data.params["target_class"], c.data.params["optimiser"]): c for c in children}
    for pair in (("obs_align", "sgd"), ("hard_switch", "sgd")):
        run = by_pair[pair]
        assert run.info.status == "FINISHED" and run.data.tags["geoadapt.retries"] == "1", pair
        steps = [m.step for m in client.get_metric_history(run.info.run_id, "train/loss")]
        assert len(steps) == len(set(steps)) + 1  # re-reported steps skipped; the final value once more
    failed = by_pair[("obs_align", "cem")]
    assert failed.info.status == "FAILED" and "overflow" in failed.data.tags["geoadapt.error"]
    nan = by_pair[("hard_switch", "cem")]
    assert nan.info.status == "FINISHED" and nan.data.tags["geoadapt.diverged"] == "true"
    assert "eval/success_rate" in nan.data.tags["geoadapt.nan_metrics"]
    assert sorted(p.name for p in Path(markers).iterdir()) == sorted(
        [f"{k}.{m}.failed" for k, m in _keys_modes(outcome, by_pair)])


def _keys_modes(outcome, by_pair):
    keys = {run_id: key for key, run_id in outcome.runs.items()}
    return [(keys[by_pair[("obs_align", "sgd")].info.run_id], "raise"),
            (keys[by_pair[("hard_switch", "sgd")].info.run_id], "exit")]


def _driver(args: list[str], cwd: Path, code: str | None = None) -> subprocess.Popen:
    """``geoadapt sweep ARGS`` in its own process; ``code``: a Python program to run instead of the command line,
    given ``sweep ARGS`` as its arguments."""
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    program = ["-m", "geoadapt.cli"] if code is None else ["-c", code]
    return subprocess.Popen([sys.executable, *program, "sweep", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_done(sweep_dir: Path, n: int, proc: subprocess.Popen, timeout: float = 150) -> list[Path]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        done = sorted((sweep_dir / DONE_DIR).glob("*.json")) if (sweep_dir / DONE_DIR).is_dir() else []
        if len(done) >= n:
            return done
        if proc.poll() is not None:
            pytest.fail(f"driver exited early: {proc.stderr.read()[-3000:]}")
        time.sleep(0.2)
    proc.kill()
    pytest.fail("no trial finished in time")


def _fresh_finals(sweep_dir: Path) -> dict[str, int]:
    """Per Tune trial directory: how many results carried freshly computed final metrics."""
    counts = {}
    for result in sweep_dir.glob("tune/trial_*/result.json"):
        lines = [json.loads(x) for x in result.read_text().splitlines() if x.strip()]
        counts[result.parent.name] = sum(1 for r in lines if r.get("trial_done") and not r.get("trial_replayed"))
    return counts


def test_driver_sigkill_then_resume(tmp_path, ray_local, mlflow_server, sweep_store):
    body = TINY + GRID + "tracking: {experiment: killed}\n"
    spec_path = _spec(tmp_path, "killed", body, sweep_store)
    address = ray_local.get_runtime_context().gcs_address
    proc = _driver(["run", str(spec_path), "--address", address, "--tracking-uri", mlflow_server,
                    "--storage", str(tmp_path / "runs"), "--quiet"], tmp_path)
    sweep_dir = tmp_path / "runs" / "killed"
    done_before = _wait_done(sweep_dir, 2, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    before = {p.name: p.stat().st_mtime_ns for p in done_before}
    run_map = read_run_map(sweep_dir)
    left = [e for e in run_map["trials"].values() if e["status"] != "FINISHED"]
    assert len(run_map["trials"]) - len(left) < 4  # the dead driver left work (trials RUNNING or never started)

    outcome = resume_sweep(sweep_dir, progress=False)
    assert outcome.total == 4 and outcome.finished == 4 and not outcome.interrupted
    client = MlflowClient(mlflow_server)
    assert len(_sweep_parents(client, "killed")) == 1
    children = _children(client, outcome.parent_run_id)
    assert len(children) == 4  # exactly one run per trial
    assert len({c.data.tags["geoadapt.trial_key"] for c in children}) == 4
    assert all(c.info.status == "FINISHED" for c in children)  # none left RUNNING
    assert client.get_run(outcome.parent_run_id).info.status == "FINISHED"
    for name, mtime in before.items():  # finished trials were not rerun
        assert (sweep_dir / DONE_DIR / name).stat().st_mtime_ns == mtime
    assert all(n <= 1 for n in _fresh_finals(sweep_dir).values())
    assert sum(_fresh_finals(sweep_dir).values()) == 4


#: A driver whose tracking thread never gets past a trial's end (a tracking server that stops answering as the
#: first trial ends): Tune's snapshot records the trial TERMINATED while the journal still has its run RUNNING.
_STUCK_DRIVER = """
import sys, threading
from geoadapt.sweep.tracking.callback import TrackingCallback
TrackingCallback._end = lambda self, *args: threading.Event().wait()
from geoadapt.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _snapshot_says(sweep_dir: Path, status: str) -> bool:
    """Tune's saved experiment state has a trial of this status (each trial's state is a JSON text in it)."""
    for path in (sweep_dir / "tune").glob("experiment_state-*.json"):
        with contextlib.suppress(ValueError, OSError):  # being rewritten
            if any(json.loads(trial)["status"] == status for trial, _ in json.loads(path.read_text())["trial_data"]):
                return True
    return False


def test_a_driver_killed_between_tunes_snapshot_and_the_runs_end_leaves_the_end_to_the_resume(
        tmp_path, ray_local, mlflow_server, sweep_store):
    """The driver dies after Tune's snapshot recorded a trial's end and before the run's end reached the journal:
    Tune runs that trial no more on resume, so the resuming driver ends its run from the trial's record."""
    body = ("fixed: {demo_timesteps: 100, iterations: 2, eval_episodes: 4, target_class: obs_align}\n"
            "space:\n  optimiser: {grid: [bc, sgd]}\nmax_concurrent_trials: 1\ntracking: {experiment: stuck}\n")
    spec_path = _spec(tmp_path, "stuck", body, sweep_store)
    address = ray_local.get_runtime_context().gcs_address
    proc = _driver(["run", str(spec_path), "--address", address, "--tracking-uri", mlflow_server,
                    "--storage", str(tmp_path / "runs"), "--quiet"], tmp_path, code=_STUCK_DRIVER)
    sweep_dir = tmp_path / "runs" / "stuck"
    (first,) = _wait_done(sweep_dir, 1, proc)
    deadline = time.monotonic() + 60
    while not _snapshot_says(sweep_dir, "TERMINATED") and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _snapshot_says(sweep_dir, "TERMINATED"), "Tune saved no snapshot with the trial ended"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    key = first.stem
    assert read_run_map(sweep_dir)["trials"][key]["status"] == "RUNNING"
    recorded, mtime = json.loads(first.read_text()), first.stat().st_mtime_ns

    outcome = resume_sweep(sweep_dir, progress=False)
    assert (outcome.total, outcome.finished, outcome.state) == (2, 2, "finished")
    client = MlflowClient(mlflow_server)
    children = _children(client, outcome.parent_run_id)
    assert len(children) == 2 and all(c.info.status == "FINISHED" for c in children)
    ended = client.get_run(outcome.runs[key])
    assert ended.data.metrics["eval/success_rate"] == recorded["metrics"]["eval/success_rate"]
    assert first.stat().st_mtime_ns == mtime  # the record is read, not written again


def test_ctrl_c_stops_cleanly_and_prints_how_to_resume(tmp_path, ray_local, mlflow_server, sweep_store):
    spec_path = _spec(tmp_path, "interrupted", TINY + GRID + "tracking: {experiment: interrupted}\n", sweep_store)
    address = ray_local.get_runtime_context().gcs_address
    proc = _driver(["run", str(spec_path), "--address", address, "--tracking-uri", mlflow_server,
                    "--storage", str(tmp_path / "runs"), "--quiet"], tmp_path)
    sweep_dir = tmp_path / "runs" / "interrupted"
    _wait_done(sweep_dir, 1, proc)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=90)
    assert proc.returncode == 130, err[-3000:]
    assert f"resume with: geoadapt sweep resume {sweep_dir.resolve()}" in err
    assert "Traceback" not in err
    client = MlflowClient(mlflow_server)
    parent_id = json.loads(out.strip().splitlines()[-1])["parent_run_id"]
    statuses = {c.info.status for c in _children(client, parent_id)}
    assert "RUNNING" not in statuses and client.get_run(parent_id).info.status == "KILLED"

    outcome = resume_sweep(sweep_dir, progress=False)
    assert outcome.finished == 4
    children = _children(client, parent_id)
    assert len(children) == 4 and all(c.info.status == "FINISHED" for c in children)


def test_rollout_pool_matches_one_evaluation(ray_local, sweep_store):
    """The pool splits an evaluation's episodes over its workers; the combined metrics equal one evaluate()."""
    import torch

    from geoadapt.adapters import build_adapter
    from geoadapt.evaluation import evaluate
    from geoadapt.policies.store import load_store
    from geoadapt.sweep.run.actors import PoolEvaluator, rollout_pool
    from geoadapt.tasks import TARGET_GOAL

    torch.set_num_threads(1)
    policies = [b.policy for b in load_store(sweep_store)]
    names = ("geoadapt-rollout-test-0", "geoadapt-rollout-test-1")
    pool = rollout_pool(names)  # noqa: F841 (keeps the workers alive)
    evaluator = PoolEvaluator(names)
    for adapter in (build_adapter("obs_align", policies, 0, None, 0), build_adapter("hard_switch", policies, None,
                                                                                      0.1, 0)):
        adapter.eval()
        direct = evaluate(adapter, TARGET_GOAL, episodes=5, seed=321)
        pooled = evaluator(adapter, TARGET_GOAL, episodes=5, seed=321)
        assert pooled["eval/episodes"] == 5
        for key in ("eval/success_rate", "eval/mean_return", "eval/mean_episode_length", "eval/switch_rate"):
            assert pooled[key] == pytest.approx(direct[key], rel=1e-6, abs=1e-9), key
    assert evaluator.rollouts is not None

    # a worker that is gone (its node died): its chunks run in the trial's process, with the same numbers, and
    # training rollouts come from a local env
    ray_local.kill(pool[1], no_restart=True)
    degraded = PoolEvaluator(names)  # the next trial's copy
    adapter = build_adapter("hard_switch", policies, None, 0.1, 0)
    adapter.eval()
    direct = evaluate(adapter, TARGET_GOAL, episodes=5, seed=321)
    pooled = degraded(adapter, TARGET_GOAL, episodes=5, seed=321)
    for key in ("eval/success_rate", "eval/mean_return", "eval/mean_episode_length", "eval/switch_rate"):
        assert pooled[key] == pytest.approx(direct[key], rel=1e-6, abs=1e-9), key
    assert degraded.workers()[1] is None and degraded.rollouts is None
    # one that dies after the trial looked it up: the evaluation still completes, here
    ray_local.kill(pool[0], no_restart=True)
    assert degraded(adapter, TARGET_GOAL, episodes=5, seed=321)["eval/mean_return"] == pytest.approx(
        direct["eval/mean_return"], rel=1e-6)
    assert degraded.workers() == [None, None]


@pytest.mark.parametrize("algorithm", ["cmaes", "gp"])
def test_cmaes_and_gp_samplers_with_asha(algorithm, tmp_path, ray_local, mlflow_server):
    """Optuna's CMA-ES and GP samplers through Tune, with ASHA on the per-iteration loss (no-op trials)."""
    body = f"""\
name: {algorithm}
trial_fn: noop
fixed: {{target_class: soft_switch, optimiser: sgd, iterations: 4}}
space:
  alpha: {{uniform: [0.1, 0.9]}}
  demo_timesteps: {{randint: [100, 400]}}
search: {{algorithm: {algorithm}, num_samples: 3, seed: 1}}
early_stopping: {{metric: train/loss, mode: min, max_t: 20, grace_period: 2}}
"""
    (tmp_path / "s.yaml").write_text(body)
    outcome = run_sweep(load_spec(tmp_path / "s.yaml"), tracking_uri=mlflow_server, storage=tmp_path,
                        progress=False)
    assert outcome.total == 3 and outcome.finished == 3 and outcome.failed == 0
    client = MlflowClient(outcome.tracking_uri)
    children = _children(client, outcome.parent_run_id)
    assert len(children) == 3
    alphas = {float(c.data.params["alpha"]) for c in children}
    assert len(alphas) == 3 and all(0.1 <= a <= 0.9 for a in alphas)


def test_model_based_repeats_resume_from_the_seed_checkpoint(tmp_path, ray_local, mlflow_server):
    """Under Optuna one trial runs all its seeds in lock step (metrics averaged, iterations reported once across
    seeds) and checkpoints each seed as it finishes: a fault in the second seed retries the trial, whose run keeps
    each iteration once, and its final metric is the mean of the two seeds' values."""
    from geoadapt.sweep.run.trainable import noop_score

    body = """\
name: repeats
trial_fn: noop
fixed: {target_class: hard_switch, optimiser: sgd, iterations: 4}
space:
  epsilon: {uniform: [0.0, 0.5]}
search: {algorithm: tpe, num_samples: 2, seed: 0}
repeats: 2
failure: {max_retries: 1}
"""
    (tmp_path / "r.yaml").write_text(body)
    faults = (FaultPlan({"target_class": "hard_switch", "seed": 1}, str(tmp_path / "m"), mode="raise",
                        after_reports=3),)
    outcome = run_sweep(load_spec(tmp_path / "r.yaml"), tracking_uri=mlflow_server, storage=tmp_path, faults=faults,
                        progress=False)
    assert outcome.finished == 2 and outcome.failed == 0
    client = MlflowClient(mlflow_server)
    children = _children(client, outcome.parent_run_id)
    assert len(children) == 2
    for child in children:
        assert child.data.metrics["seeds/n"] == 2 and child.data.tags["geoadapt.retries"] == "1"
        assert _children(client, child.info.run_id) == []  # plain repeats: no seed runs
        steps = [m.step for m in client.get_metric_history(child.info.run_id, "train/loss")]
        assert sorted(set(steps)) == [0, 1, 2, 3] and len(steps) == 5  # each iteration once, plus the final
        cfg = json.loads((outcome.sweep_dir / DONE_DIR / f"{child.data.tags['geoadapt.trial_key']}.json").read_text())
        scores = [noop_score(TrialConfig.model_validate({**cfg["config"], "seed": s}).resolved()) for s in (0, 1)]
        assert child.data.metrics["eval/success_rate"] == pytest.approx(sum(scores) / 2)


def test_a_rewritten_store_reaches_the_trials_of_a_reused_worker(tmp_path, ray_local):
    """A worker process keeps the bases it fetched, keyed by the store's identity (directory and files' times): a
    store rewritten under the same path is fetched again, as the base-policy actor reloads it."""
    import torch

    from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
    from geoadapt.policies.store import StoreEntry, save_store
    from geoadapt.sweep.run.actors import base_policy_actor, frozen_bases
    from geoadapt.tasks import CarGoal

    def store(goal: tuple[float, float], std: float) -> str:
        policy = GaussianMLPPolicy(PolicyConfig.of_task(CarGoal))
        with torch.no_grad():
            policy.log_std.fill_(std)
        entry = StoreEntry(name="only", goal=goal, seed=0, policy=policy.freeze(), env={}, ppo={}, env_steps=0,
                           success_rate=0.0, eval_episodes=0, mean_return=0.0)
        return str(save_store(tmp_path / "bases", [entry]))

    path = store((30.0, 0.0), -1.0)
    base_policy_actor()
    (first,) = frozen_bases(path)
    assert first.goal == (30.0, 0.0)
    time.sleep(0.01)  # a later modification time for the rewrite
    store((0.0, 30.0), -2.0)
    (second,) = frozen_bases(path)
    assert second.goal == (0.0, 30.0) and float(second.policy.log_std[0]) == -2.0
    assert frozen_bases(path)[0] is second  # fetched once per store version


def test_a_worker_process_fetches_the_plan_once(ray_local):
    """The context's plan travels as an object ref (a 2,048-entry plan costs ~20 ms to unpickle, per trial if it
    rode in the context); each process resolves it once, to the driver's entries."""
    from geoadapt.sweep.run.trainable import plan_entries
    from geoadapt.sweep.spec.space import make_entry

    plan = tuple(make_entry({"target_class": "obs_align", "optimiser": "cem", "seed": s}, f"t{s}") for s in range(3))
    ref = ray.put(plan)
    first = plan_entries(ref)
    assert first == plan and plan_entries(ref) is first  # fetched once, then kept
    assert plan_entries(plan) is plan and plan_entries(None) is None  # a plan given as itself is itself
