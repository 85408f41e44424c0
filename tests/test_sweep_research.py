"""Research-grade sweeps: seed-group aggregation against hand-computed values; a reproducible search (grid,
random, TPE); provenance on the parent run and in sweep.json; the sweep -> group -> seed hierarchy in MLflow with
exactly one run per group and per seed across a retry and a resume; ``sweep best`` (a spec that validates,
dry-runs and re-runs to the same numbers, and ``--reevaluate``); ``sweep diff``; the cache directory trials see.
Sweeps here use the no-op trial (a deterministic pseudo-score per config and seed), so they cost Tune's overhead
only."""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path

import pytest
import yaml

from geoadapt.cli import main
from geoadapt.sweep.run.seeds import aggregate, group_metrics, iqm, lcb, reduce_evaluations, step_metrics
from geoadapt.sweep.run.trainable import noop_score
from geoadapt.sweep.spec import load_spec, parse_spec, plan_trials
from geoadapt.sweep.tracking.mlflow_runs import read_run_map
from geoadapt.trial import TrialConfig


# -- aggregation (no Ray) --------------------------------------------------------------------------------------
@pytest.mark.exact
def test_seed_aggregates_match_hand_computed_values():
    v = [0.2, 0.5, 0.9, 0.4]
    assert aggregate(v, "mean") == pytest.approx(0.5)
    assert iqm(v) == pytest.approx(0.45)  # sorted 0.2 0.4 0.5 0.9, one cut each end: (0.4 + 0.5) / 2
    sd = math.sqrt((0.09 + 0.0 + 0.16 + 0.01) / 3)  # sample std: squared deviations from 0.5, / (N - 1)
    assert lcb(v, "max") == pytest.approx(0.5 - sd / 2) == pytest.approx(0.352803, abs=1e-6)
    assert lcb(v, "min") == pytest.approx(0.5 + sd / 2)
    assert iqm([1.0, 2.0, 10.0]) == pytest.approx(13 / 3)  # N=3: floor(3/4) = 0 cut, the plain mean
    assert iqm([0.0, 1.0, 2.0, 3.0, 4.0, 100.0, -100.0, 5.0]) == pytest.approx(2.5)  # 2 cut each end
    assert lcb([0.7], "max") == 0.7  # one seed: no spread
    assert math.isnan(aggregate([0.1, math.nan], "iqm"))  # a diverged seed is never averaged away
    assert reduce_evaluations([0.1, 0.7, 0.3], "last") == 0.3
    assert reduce_evaluations([0.1, 0.7, 0.3], "best", "max") == 0.7
    assert reduce_evaluations([0.1, 0.7, 0.3], "best", "min") == 0.1
    assert reduce_evaluations([0.1, 0.7, 0.3], "mean") == pytest.approx(1.1 / 3)
    seeds = [{"eval/success_rate": 0.2, "train/loss": 1.0}, {"eval/success_rate": 0.6, "train/loss": 3.0},
             {"eval/success_rate": 0.7, "train/loss": 2.0}]
    g = group_metrics(seeds, "eval/success_rate", "lcb", "max")
    sd3 = statistics.stdev([0.2, 0.6, 0.7])
    assert g["eval/success_rate"] == pytest.approx(0.5 - sd3 / math.sqrt(3))
    assert g["eval/success_rate/mean"] == pytest.approx(0.5) and g["eval/success_rate/std"] == pytest.approx(sd3)
    assert (g["eval/success_rate/min"], g["eval/success_rate/max"]) == (0.2, 0.7)
    assert g["train/loss"] == pytest.approx(2.0) and g["seeds/n"] == 3
    step = step_metrics({0: {"train/loss": 1.0, "x/y": 4.0}, 1: {"train/loss": 3.0, "x/y": 2.0}}, "train/loss", "lcb",
                        "min")
    assert step["train/loss"] == pytest.approx(2.0 + statistics.stdev([1.0, 3.0]) / math.sqrt(2))
    assert step["x/y"] == 3.0


# -- reproducible search ----------------------------------------------------------------------------------------
@pytest.mark.exact
def test_grid_and_random_propose_the_same_trials_in_the_same_order():
    grid = ("name: g\nfixed: {demo_timesteps: 100}\nspace:\n  target_class: {grid: [obs_align, hard_switch]}\n"
            "  optimiser: {grid: [cem, sgd]}\n  epsilon: {grid: [0.0, 0.3], when: {target_class: hard_switch}}\n")
    rand = grid.replace("fixed:", "search: {algorithm: random, num_samples: 3, seed: 5}\nfixed:") + \
        "  optim.lr: {loguniform: [1.0e-3, 1.0e-1], when: {optimiser: sgd}}\n"
    for text in (grid, rand):
        a, b = plan_trials(parse_spec(text).spec), plan_trials(parse_spec(text).spec)
        assert [(t.key, t.config) for t in a.trials] == [(t.key, t.config) for t in b.trials]


NOOP = "trial_fn: noop\nfixed: {target_class: hard_switch, optimiser: sgd, iterations: 3}\n"


def _write(tmp_path: Path, name: str, body: str) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(f"name: {name}\n{body}")
    return path


def _proposed(sweep_dir: Path) -> list[dict]:
    """Configs in the order the searcher proposed them (trials run one at a time)."""
    records = sorted((sweep_dir / "done").glob("*.json"), key=lambda p: p.stat().st_mtime_ns)
    return [json.loads(p.read_text())["config"] for p in records]


@pytest.mark.integration
def test_tpe_proposes_the_same_trials_in_the_same_order(tmp_path, ray_local, mlflow_server):
    from geoadapt.sweep.run.runner import run_sweep

    body = NOOP + """\
space:
  epsilon: {uniform: [0.0, 0.5]}
  demo_timesteps: {randint: [100, 400]}
search: {algorithm: tpe, num_samples: 4, seed: 11}
max_concurrent_trials: 1
"""
    runs = []
    for name in ("tpe-a", "tpe-b"):
        spec = _write(tmp_path, name, body)
        out = run_sweep(load_spec(spec), tracking_uri=mlflow_server, storage=tmp_path / "runs", progress=False)
        assert out.finished == 4
        runs.append(_proposed(out.sweep_dir))
    assert runs[0] == runs[1] and len({json.dumps(c, sort_keys=True) for c in runs[0]}) == 4


# -- seed groups, hierarchy, provenance, best, diff, cache --------------------------------------------------------
GROUPS = NOOP + """\
space:
  epsilon: {grid: [0.1, 0.3]}
seeds: {per_trial: 3, aggregate: lcb}
failure: {max_retries: 1}
tracking: {experiment: seed-groups}
"""


def _children(client, parent_id: str) -> list:
    exp = client.get_run(parent_id).info.experiment_id
    return client.search_runs([exp], f"tags.`mlflow.parentRunId` = '{parent_id}'", max_results=1000)


def _expected(cfg: dict, seeds: list[int]) -> list[float]:
    return [noop_score(TrialConfig.model_validate({**cfg, "seed": s}).resolved()) for s in seeds]


@pytest.fixture(scope="module")
def group_sweep(tmp_path_factory, ray_local, mlflow_server):
    """A grid of two configs x 3 seeds (lcb): seed 1 of epsilon 0.1 raises once (retried), seed 2 of epsilon 0.3
    fails with no retry left (the trial fails), then ``sweep resume`` reruns it."""
    from faults import FaultPlan

    from geoadapt.sweep.run.runner import resume_sweep, run_sweep

    tmp = tmp_path_factory.mktemp("groups")
    markers = str(tmp / "markers")
    faults = (FaultPlan({"epsilon": 0.1, "seed": 1}, markers, mode="raise", after_reports=2),
              FaultPlan({"epsilon": 0.3, "seed": 2}, markers, mode="raise", after_reports=1, times=2))
    spec = _write(tmp, "groups", GROUPS)
    first = run_sweep(load_spec(spec), tracking_uri=mlflow_server, storage=tmp / "runs", faults=faults,
                      progress=False)
    assert first.finished == 1 and first.failed == 1
    outcome = resume_sweep(first.sweep_dir, progress=False)
    return tmp, first, outcome


@pytest.mark.integration
def test_seed_groups_nest_in_mlflow_one_run_per_group_and_seed(group_sweep, mlflow_server):
    from mlflow.tracking import MlflowClient

    _, first, outcome = group_sweep
    assert outcome.finished == 2 and outcome.failed == 0 and not outcome.interrupted
    client = MlflowClient(mlflow_server)
    parent = client.get_run(outcome.parent_run_id)
    groups = _children(client, outcome.parent_run_id)
    assert len(groups) == 2  # one group run per config across the retry and the resume
    for group in groups:
        assert group.info.status == "FINISHED" and group.data.tags["geoadapt.role"] == "group"
        p = group.data.params
        assert p["seeds"] == "0,1,2" and p["seeds_aggregate"] == "lcb" and p["target_class"] == "hard_switch"
        seeds = _children(client, group.info.run_id)
        assert sorted(int(s.data.params["seed"]) for s in seeds) == [0, 1, 2]  # one run per seed
        cfg = {k: v for k, v in json.loads((outcome.sweep_dir / "done" / f"{p['trial_key']}.json").read_text())[
            "config"].items()}
        values = _expected(cfg, [0, 1, 2])
        m = group.data.metrics
        sd = statistics.stdev(values)
        assert m["eval/success_rate"] == pytest.approx(statistics.mean(values) - sd / math.sqrt(3))
        assert m["eval/success_rate/std"] == pytest.approx(sd)
        assert (m["eval/success_rate/min"], m["eval/success_rate/max"]) == pytest.approx((min(values), max(values)))
        assert m["seeds/n"] == 3
        for s in seeds:
            assert s.info.status == "FINISHED" and s.data.tags["geoadapt.role"] == "seed"
            sp = s.data.params
            for k in ("target_class", "optimiser", "epsilon", "iterations", "seeds_aggregate"):
                assert sp[k] == p[k], k  # the group's params, so filtering keeps the seeds
            assert s.data.metrics["eval/success_rate"] == pytest.approx(values[int(sp["seed"])])
            steps = [h.step for h in client.get_metric_history(s.info.run_id, "train/loss")]
            assert len(steps) == len(set(steps)) + 1 and set(steps) == {0, 1, 2}  # no step twice (+ the final)
        group_steps = [h.step for h in client.get_metric_history(group.info.run_id, "train/loss")]
        # Every step but the final is logged once, the final at the last step (a seed finishing before the others
        # reported step 0 checkpoints without claiming step 0's row: TrialReport.checkpoint_only)
        assert sorted(group_steps) == [0, 1, 2, 2], group_steps
    by_eps = {g.data.params["epsilon"]: g for g in groups}
    assert by_eps["0.1"].data.tags["geoadapt.retries"] == "1"
    run_map = read_run_map(outcome.sweep_dir)
    assert sum(len(e["seeds"]) for e in run_map["trials"].values()) == 6
    # the sweep's parent: provenance and the reductions it optimised
    tags, params = parent.data.tags, parent.data.params
    assert len(tags["geoadapt.git_commit"]) == 40 and tags["geoadapt.git_dirty"] in ("true", "false")
    for pkg in ("geoadapt", "torch", "ray", "optuna", "mlflow", "gymnasium", "pymunk", "numpy"):
        assert tags[f"geoadapt.version.{pkg}"] and params[f"version.{pkg}"] == tags[f"geoadapt.version.{pkg}"]
    assert params["metric_reduction"] == "last" and params["seeds_aggregate"] == "lcb"
    meta = json.loads((outcome.sweep_dir / "sweep.json").read_text())
    assert meta["provenance"]["git_commit"] == tags["geoadapt.git_commit"] and meta["metric_reduction"] == "last"
    assert meta["provenance"]["packages"]["ray"] == tags["geoadapt.version.ray"]
    # the artifact cache every trial was given: beside the sweep directories, shared by later sweeps
    assert meta["cache_dir"] == str(outcome.sweep_dir.parent / "cache")
    assert by_eps["0.3"].data.tags["geoadapt.info.cache_dir"] == meta["cache_dir"]


@pytest.mark.integration
def test_best_writes_a_runnable_spec_that_reproduces_the_estimate(group_sweep, mlflow_server, capsys):
    from geoadapt.sweep.run.runner import run_sweep

    tmp, _, outcome = group_sweep
    out = tmp / "best.yaml"
    assert main(["sweep", "best", str(outcome.sweep_dir), "--top", "2", "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    text = out.read_text()
    assert "Code version:" in text and summary["configs"][0]["value"] >= summary["configs"][1]["value"]
    loaded = load_spec(out)
    spec = loaded.spec
    assert spec.name == "groups-best" and spec.seeds.per_trial == 3 and spec.seeds.aggregate == "lcb"
    assert set(TrialConfig.model_fields) - {"goal", "base_policies", "task"} <= set(spec.fixed) | set(spec.configs[0])
    assert spec.task == "cargoal"  # the spec's own top-level key
    assert main(["sweep", "run", str(out), "--dry-run"]) == 0
    dry = json.loads(capsys.readouterr().out)
    assert dry["trials"] == 2
    entries = yaml.safe_load(text)["configs"]
    assert [c["config"]["epsilon"] for c in dry["first"]] == [e["epsilon"] for e in entries]
    rerun = run_sweep(loaded, tracking_uri=mlflow_server, storage=tmp / "runs", progress=False)
    assert rerun.finished == 2
    records = sorted((rerun.sweep_dir / "done").glob("*.json"))
    values = [json.loads(p.read_text())["metrics"]["eval/success_rate"] for p in records]
    assert values == pytest.approx([c["value"] for c in summary["configs"]])  # the same numbers again

    assert main(["sweep", "best", str(outcome.sweep_dir), "--reevaluate", "2", "--quiet"]) == 0
    result = json.loads(capsys.readouterr().out)["reevaluation"]
    assert result["seeds"] == [3, 4]  # above every seed the sweep used
    row = result["configs"][0]
    best_cfg = yaml.safe_load(text)
    cfg = {**best_cfg["fixed"], **best_cfg["configs"][0], "base_policies": None}
    fresh = _expected({k: v for k, v in cfg.items() if k != "base_policies"}, [3, 4])
    assert row["sweep_estimate"] == pytest.approx(summary["configs"][0]["value"])
    assert row["reevaluated"] == pytest.approx(statistics.mean(fresh) - statistics.stdev(fresh) / math.sqrt(2))
    assert row["gap"] == pytest.approx(row["reevaluated"] - row["sweep_estimate"])

    # diff: the best spec's sweep against the original
    assert main(["sweep", "diff", str(outcome.sweep_dir), str(rerun.sweep_dir), "--json"]) == 0
    diff = json.loads(capsys.readouterr().out)
    assert diff["spec"]["name"] == ["groups", "groups-best"]
    assert "space.epsilon.grid" in diff["spec"] and "seeds.per_trial" not in diff["spec"]
    metas = [json.loads((d / "sweep.json").read_text())["provenance"] for d in (outcome.sweep_dir, rerun.sweep_dir)]
    assert set(diff["versions"]) <= {"git_commit", "git_dirty"}  # same packages; the shared tree may have moved on
    assert diff["versions"] == {k: [metas[0][k], metas[1][k]] for k in ("git_commit", "git_dirty")
                                if metas[0][k] != metas[1][k]}
    assert main(["sweep", "diff", str(outcome.sweep_dir), str(outcome.sweep_dir)]) == 0
    assert "spec: identical" in capsys.readouterr().out


@pytest.mark.exact
def test_best_and_diff_of_no_sweep_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["sweep", "best", "nosuch"]) == 2
    assert main(["sweep", "diff", "nosuch", "other"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("nosuch" in e and "not a sweep directory" in e for e in err)


@pytest.mark.integration
def test_early_stopping_sees_the_seed_aggregate(tmp_path, ray_local, mlflow_server):
    """ASHA's metric in every per-iteration result is the seed group's aggregate at that iteration: the no-op
    trial's loss is (1 + seed mod 3) / (s + 1), so seeds 0, 1, 2 give 1, 2, 3 over (s + 1) and lcb (mode min) is
    (2 + std/sqrt(3)) / (s + 1) with std = 1."""
    from geoadapt.sweep.run.runner import run_sweep

    body = NOOP.replace("iterations: 3", "iterations: 4") + (
        "seeds: {per_trial: 3, aggregate: lcb}\n"
        "early_stopping: {metric: train/loss, mode: min, max_t: 50, grace_period: 2}\n")
    out = run_sweep(load_spec(_write(tmp_path, "asha", body)), tracking_uri=mlflow_server, storage=tmp_path,
                    progress=False)
    assert out.finished == 1
    (result,) = out.sweep_dir.glob("tune/trial_*/result.json")
    rows = [json.loads(x) for x in result.read_text().splitlines() if x.strip()]
    losses = {r["step"]: r["train/loss"] for r in rows if "train/loss" in r and not r.get("trial_done")}
    assert sorted(losses) == [0, 1, 2, 3]
    for s, value in losses.items():
        assert value == pytest.approx((2.0 + 1.0 / math.sqrt(3)) / (s + 1))


@pytest.mark.integration
def test_real_seed_group_matches_sequential_trials(tmp_path, ray_local, mlflow_server, sweep_store):
    """A seed group of real (tiny) adaptation trials, its seeds run side by side in threads, gives each seed the
    numbers ``run_trial`` gives that seed alone, and the group the mean of them."""
    from mlflow.tracking import MlflowClient

    from geoadapt.policies.store import load_store
    from geoadapt.sweep.run.runner import run_sweep
    from geoadapt.trial import run_trial

    body = (f"base_policies: {sweep_store}\n"
            "fixed: {target_class: hard_switch, optimiser: sgd, epsilon: 0.2, demo_timesteps: 100, iterations: 2,"
            " eval_episodes: 4}\nseeds: {per_trial: 2, aggregate: mean}\n")
    out = run_sweep(load_spec(_write(tmp_path, "real", body)), tracking_uri=mlflow_server, storage=tmp_path,
                    progress=False)
    assert out.finished == 1
    client = MlflowClient(mlflow_server)
    (group,) = _children(client, out.parent_run_id)
    seeds = sorted(_children(client, group.info.run_id), key=lambda r: int(r.data.params["seed"]))
    bases = load_store(sweep_store)
    alone = [run_trial({"target_class": "hard_switch", "optimiser": "sgd", "epsilon": 0.2, "demo_timesteps": 100,
                        "iterations": 2, "eval_episodes": 4, "seed": s, "base_policies": str(sweep_store)},
                       bases=bases).metrics for s in (0, 1)]
    for run, ref in zip(seeds, alone, strict=True):
        for k in ("eval/success_rate", "eval/mean_return", "train/loss"):
            assert run.data.metrics[k] == pytest.approx(ref[k], rel=1e-6, abs=1e-9), k
    mean_return = (alone[0]["eval/mean_return"] + alone[1]["eval/mean_return"]) / 2
    assert group.data.metrics["eval/mean_return"] == pytest.approx(mean_return, rel=1e-6)


@pytest.mark.exact
def test_resume_of_a_sweep_started_before_the_run_journal_is_one_line_exit_2(tmp_path, capsys):
    """A sweep directory of the earlier layout (run map ``mlflow_runs.json``) is refused before Ray starts, with the
    commit that started it, and nothing in it is changed."""
    sweep = tmp_path / "old"
    sweep.mkdir()
    text = (Path(__file__).resolve().parents[1] / "sweeps" / "quickstart.yaml").read_text()
    meta = {"spec_text": text, "spec_path": None, "tracking_uri": f"sqlite:///{tmp_path / 'm.db'}",
            "provenance": {"git_commit": "b016447", "git_dirty": False}}
    (sweep / "sweep.json").write_text(json.dumps(meta))
    (sweep / "mlflow_runs.json").write_text(json.dumps({"trials": {}}))
    before = sorted((p.name, p.read_bytes()) for p in sweep.iterdir())
    assert main(["sweep", "resume", str(sweep)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "mlflow_runs.json" in err[0] and "b016447" in err[0], err
    assert sorted((p.name, p.read_bytes()) for p in sweep.iterdir()) == before
    assert not (tmp_path / "m.db").exists()
