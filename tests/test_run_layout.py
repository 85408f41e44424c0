"""The MLflow run layout has one owner, :mod:`geoadapt.mlflow.tags`: no ``geoadapt.*`` tag is spelled anywhere else in
the package, and the report reads every role that scores a configuration. A sweep of seed groups
(``seeds.per_trial: 2``) is reported with every configuration over its seeds, read from the seed runs, each seed once
(never its group run's aggregate beside it)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from geoadapt.mlflow import tags

ROOT = Path(__file__).resolve().parent.parent / "geoadapt"
#: Not MLflow's: the metadata keys of a submitted Ray job (``geoadapt.sweep``, ``geoadapt.spec``, ...), which Ray's
#: jobs API keeps and :mod:`geoadapt.sweep.jobs` alone writes and reads.
RAY_JOB_METADATA = ROOT / "sweep" / "jobs.py"
#: a string literal that is a geoadapt tag name: ``"geoadapt.role"``, ``f"geoadapt.info.{k}"``
TAG_LITERAL = re.compile(r"""f?["']geoadapt\.(role|sweep|spec_hash|code_version|outcome|git_|version\.|create_token|"""
                         r"""trial_key|seed_index|sweep_run_id|tune_trial_id|defaulted|retries|error|early_stopped|"""
                         r"""diverged|nan_metrics|info\.|trial|rank|metric|value|config_mean|seeds|view_key)""")


@pytest.mark.exact
def test_no_geoadapt_tag_is_spelled_outside_the_layout_module():
    spelled = [f"{path.relative_to(ROOT.parent)}:{n}" for path in sorted(ROOT.rglob("*.py"))
               if path not in (ROOT / "mlflow" / "tags.py", RAY_JOB_METADATA)
               for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1) if TAG_LITERAL.search(line)]
    assert spelled == []
    own = {v for k, v in vars(tags).items() if k.isupper() and isinstance(v, str) and v.startswith("geoadapt.")}
    assert all(TAG_LITERAL.match(f'"{name}"') for name in own)  # the check above knows every tag the module has


@pytest.mark.exact
def test_the_report_reads_trial_and_seed_runs_and_no_group_or_sweep_run():
    assert tags.SCORED_ROLES == {tags.Role.TRIAL, tags.Role.SEED}
    assert set(tags.Role) - tags.SCORED_ROLES == {tags.Role.SWEEP, tags.Role.GROUP}
    assert tags.role_filter(tags.Role.SWEEP) == "tags.`geoadapt.role` = 'sweep'"


GROUPS = """\
name: pairs
trial_fn: noop
fixed: {target_class: hard_switch, optimiser: sgd, iterations: 3, demo_timesteps: 500}
space:
  epsilon: {grid: [0.1, 0.3]}
seeds: {per_trial: 2, aggregate: mean}
tracking: {experiment: pairs}
"""


@pytest.mark.integration
def test_a_sweep_of_seed_groups_is_reported_with_every_config_over_its_seeds(tmp_path, ray_local, new_mlflow_store,
                                                                             cli_in_process):
    from geoadapt.mlflow.runs import MlflowClient
    from geoadapt.report.runs import load_sweep_runs
    from geoadapt.sweep.run.runner import run_sweep
    from geoadapt.sweep.run.trainable import noop_score
    from geoadapt.sweep.spec import load_spec
    from geoadapt.trial import TrialConfig

    uri = new_mlflow_store(tmp_path / "mlflow.db")
    spec = tmp_path / "pairs.yaml"
    spec.write_text(GROUPS)
    outcome = run_sweep(load_spec(spec), tracking_uri=uri, storage=tmp_path / "runs", progress=False)
    assert outcome.finished == 2

    client = MlflowClient(tracking_uri=uri)
    runs = load_sweep_runs(client, "pairs")
    assert len(runs.trials) == 4 and len(runs.complete) == 4  # 2 configs x 2 seeds; no group run among them
    by_config: dict[tuple, list] = {}
    for trial in runs.trials:
        assert not set(trial.params) & tags.LAYOUT_PARAMS  # where a run sits is no part of its configuration
        by_config.setdefault(trial.config_key(), []).append(trial)
    assert len(by_config) == 2 and all(len(seeds) == 2 for seeds in by_config.values())
    for seeds in by_config.values():
        assert sorted(t.params["seed"] for t in seeds) == ["0", "1"]
        for t in seeds:
            config = TrialConfig.model_validate({"target_class": "hard_switch", "optimiser": "sgd", "iterations": 3,
                                                 "demo_timesteps": 500, "epsilon": float(t.params["epsilon"]),
                                                 "seed": int(t.params["seed"])})
            assert t.metrics["eval/success_rate"] == pytest.approx(noop_score(config.resolved()))

    out = tmp_path / "report"
    proc = cli_in_process(["report", "--experiment", "pairs", "--tracking-uri", uri, "--out", str(out)])
    assert proc.returncode == 0, proc.stderr
    table = (out / "results.md").read_text()
    assert "4 trial runs: 4 complete, 0 missing or incomplete." in table
    for epsilon in ("0.1", "0.3"):  # each config over its 2 seeds, in the demo-size table and the epsilon table
        assert re.search(rf"\| hard_switch \+ sgd \(epsilon={epsilon}, iterations=3\) \| 500 \| [0-9.]+ \| 2 \|", table)
        assert re.search(rf"\| {epsilon} \| 0.9 \| sgd \| 500 \| 2 \|", table)
