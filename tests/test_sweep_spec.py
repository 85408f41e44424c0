"""Sweep specs: validation (malformed specs exit 2 naming the field, no traceback, no Ray), space compilation
(grid, conditionals, skipped pairs, random sampling, Optuna define-by-run) and the dry run. No Ray here."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import optuna
import pytest

from geoadapt.cli import main
from geoadapt.sweep.spec import SpecError, TrialEntry, load_spec, parse_spec, plan_trials
from geoadapt.sweep.spec.space import PAIR, DefineByRun
from geoadapt.trial import TrialConfig, pair_reason

pytestmark = pytest.mark.exact

ROOT = Path(__file__).resolve().parent.parent

GOOD = """\
name: t
fixed: {demo_timesteps: 100, iterations: 2, eval_episodes: 4}
search: {algorithm: grid}
space:
  target_class: {grid: [obs_align, hard_switch]}
  optimiser: {grid: [cem, sgd]}
"""

# (spec text, substrings the one-line error must contain)
BAD_SPECS = {
    "unknown_top_key": ("nmae: t\nname: t\nfixed: {target_class: obs_align, optimiser: cem}\n", ["nmae", "unknown key",
                                                                                                "line 1"]),
    "unknown_nested_key": (GOOD.replace("search: {algorithm: grid}", "search: {algo: grid}"),
                           ["search.algo", "unknown key", "line 3"]),
    "wrong_type_repeats": (GOOD + "repeats: two\n", ["repeats", "line 7"]),
    "zero_concurrency": (GOOD + "max_concurrent_trials: 0\n", ["max_concurrent_trials", "line 7"]),
    "unknown_class": (GOOD.replace("[obs_align, hard_switch]", "[obs_align, warp_drive]"),
                      ["space.target_class.grid[1]", "warp_drive", "line 5"]),
    "unknown_optimiser_fixed": ("name: t\nfixed: {target_class: obs_align, optimiser: adam}\n",
                                ["fixed.optimiser", "adam", "line 2"]),
    "empty_space": ("name: t\nfixed: {target_class: obs_align, optimiser: cem}\nspace: {}\n", ["space", "empty",
                                                                                             "line 3"]),
    "epsilon_without_hysteresis": ("name: t\nfixed: {target_class: obs_align, optimiser: sgd}\nspace:\n"
                                   "  epsilon: {grid: [0.1, 0.2]}\n", ["space.epsilon", "hard_switch", "line 4"]),
    "uniform_bounds_reversed": (GOOD.replace("search: {algorithm: grid}", "search: {algorithm: random}")
                                + "  alpha: {uniform: [0.9, 0.1], when: {target_class: hard_switch}}\n",
                                ["space.alpha", "low", "line 7"]),
    "loguniform_nonpositive": (GOOD.replace("search: {algorithm: grid}", "search: {algorithm: random}")
                               + "  optim.lr: {loguniform: [0.0, 0.1], when: {optimiser: sgd}}\n",
                               ["space.optim.lr", "loguniform", "line 7"]),
    "randint_float_bounds": (GOOD.replace("search: {algorithm: grid}", "search: {algorithm: random}")
                             + "  demo_timesteps: {randint: [10.5, 100]}\n", ["space.demo_timesteps", "line 7"]),
    "two_distributions": (GOOD + "  alpha: {grid: [0.5], choice: [0.1]}\n", ["space.alpha", "exactly one",
                                                                              "line 7"]),
    "unknown_trial_field": (GOOD + "  epsilonn: {grid: [0.1]}\n", ["space.epsilonn", "unknown trial field",
                                                                   "line 7"]),
    "unknown_algorithm": (GOOD.replace("algorithm: grid", "algorithm: bayes"), ["search.algorithm", "line 3"]),
    "when_unknown_field": (GOOD + "  epsilon: {grid: [0.1], when: {target_clas: hard_switch}}\n",
                           ["space.epsilon.when.target_clas", "neither searched, fixed nor set", "line 7"]),
    "when_impossible_value": (GOOD + "  epsilon: {grid: [0.1], when: {target_class: soft_switch}}\n",
                              ["space.epsilon.when.target_class", "soft_switch", "line 7"]),
    "grid_with_sampled_param": (GOOD + "  alpha: {uniform: [0.1, 0.9], when: {target_class: hard_switch}}\n",
                                ["space.alpha", "sampling algorithm", "line 7"]),
    "tpe_without_num_samples": (GOOD.replace("algorithm: grid", "algorithm: tpe"), ["search", "num_samples"]),
    "yaml_syntax": ("name: t\nfixed: {target_class: obs_align\n", ["invalid YAML", "line"]),
    "duplicate_key": ("name: t\nname: u\n", ["name", "duplicate key", "line 2"]),
    "every_pair_skipped": ("name: t\nfixed: {target_class: scratch, optimiser: cem}\n", ["fixed.optimiser",
                                                                                        "scratch"]),
    "bad_name": (GOOD.replace("name: t", "name: 'has space'"), ["name", "line 1"]),
    "bad_mode": (GOOD + "mode: maximise\n", ["mode", "line 7"]),
    "goal_in_fixed": ("name: t\nfixed: {target_class: obs_align, optimiser: cem, goal: [1, 2]}\n",
                      ["fixed.goal", "targets"]),
    "bad_optimiser_setting": ("name: t\nfixed: {target_class: obs_align, optimiser: cem, optim: {population: 2}}\n",
                              ["fixed.optim", "population"]),
    "missing_class": ("name: t\nfixed: {optimiser: cem}\n", ["target_class", "required"]),
    "not_a_mapping": ("- name: t\n", ["YAML mapping"]),
    "bad_target": (GOOD + "targets: [[1, 2, 3]]\n", ["targets[0]", "line 7"]),
    "cycle": (GOOD.replace("search: {algorithm: grid}", "search: {algorithm: random}")
              + "  alpha: {choice: [0.1, 0.2], when: {epsilon: 0.1}}\n"
              + "  epsilon: {choice: [0.1, 0.2], when: {alpha: 0.1}}\n", ["cycle"]),
    "seeds_and_repeats": (GOOD + "repeats: 2\nseeds: {per_trial: 3}\n", ["seeds", "repeats", "line 8"]),
    "seeds_bad_aggregate": (GOOD + "seeds: {per_trial: 3, aggregate: median}\n", ["seeds.aggregate", "line 7"]),
    "seeds_zero": (GOOD + "seeds: {per_trial: 0}\n", ["seeds.per_trial", "line 7"]),
    "seed_searched_with_seeds": (GOOD + "  seed: {grid: [1, 2]}\nseeds: {per_trial: 2}\n", ["space.seed", "seeds",
                                                                                           "line 7"]),
    "bad_metric_reduction": (GOOD + "metric_reduction: median\n", ["metric_reduction", "line 7"]),
    "configs_and_space_overlap": (GOOD + "configs: [{optimiser: cem}]\n", ["configs[0].optimiser",
                                                                          "searched in space", "line 7"]),
    "configs_set_the_targets_goal": ("name: t\nfixed: {target_class: obs_align, optimiser: cem}\n"
                                     "targets: [[1, 2], [3, 4]]\nconfigs: [{goal: [5, 6]}]\n",
                                     ["configs[0].goal", "targets"]),
    "mapping_of_a_plain_field": (GOOD + "  epsilon: {grid: [{a: 1}], when: {target_class: hard_switch}}\n",
                                 ["space.epsilon", "mappings", "line 7"]),
    "env_mapping_and_scalar": (GOOD + "  env: {grid: [{}, 0.4]}\n", ["space.env", "mapping", "line 7"]),
    "env_whole_and_dotted": (GOOD + "  env: {grid: [{}, {friction: 0.4}]}\n  env.mass: {grid: [1800]}\n",
                             ["space.env", "env.mass", "one place"]),
    "env_mapping_and_fixed": (GOOD.replace("eval_episodes: 4}", "eval_episodes: 4, env: {friction: 0.5}}")
                              + "  env: {grid: [{}, {friction: 0.4}]}\n", ["space.env.grid[1]", "friction",
                                                                           "fixed.env"]),
    "env_mapping_unknown_key": (GOOD + "  env: {grid: [{}, {frictoin: 0.4}]}\n", ["env", "frictoin"]),
    "env_mapping_bad_value": (GOOD + "  env: {grid: [{}, {mass: -1}]}\n", ["env", "mass"]),
    "configs_unknown_field": ("name: t\nfixed: {target_class: obs_align, optimiser: cem}\nconfigs:\n"
                              "  - {iterations: 2}\n  - {iteratons: 3}\n",
                              ["configs[1].iteratons", "unknown trial field", "line 5"]),
    "configs_with_tpe": ("name: t\nfixed: {target_class: obs_align, optimiser: cem}\nconfigs: [{iterations: 2}]\n"
                         "search: {algorithm: tpe, num_samples: 2}\n", ["configs", "grid"]),
    "configs_bad_value": ("name: t\nfixed: {target_class: obs_align, optimiser: cem}\nconfigs:\n"
                          "  - {iterations: 0}\n", ["configs[0].iterations", ">= 1"]),
    "outage_limit_zero": (GOOD + "tracking: {outage_limit_s: 0}\n", ["tracking.outage_limit_s", "line 7"]),
    "outage_limit_text": (GOOD + "tracking: {outage_limit_s: soon}\n", ["tracking.outage_limit_s", "line 7"]),
    "retry_past_the_limit": (GOOD + "tracking: {outage_limit_s: 10, retry_max_s: 60}\n",
                             ["tracking", "retry_max_s 60 exceeds outage_limit_s 10"]),
    "tracking_unknown_key": (GOOD + "tracking: {outage_limit: 10}\n", ["tracking.outage_limit", "line 7"]),
}


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(text)
    return path


def test_goals_of_several_targets_reach_the_trial_exactly():
    """Several targets become a grid over ``goal``: each trial gets its goal as given, to the last bit (they were
    once rounded to six significant digits on the way), under grid and under Optuna alike."""
    goals = [(21.21320343559643, 21.213203435596427), (1.0000001, -3.14159265358979)]
    targets = "targets: [" + ", ".join(f"[{x!r}, {y!r}]" for x, y in goals) + "]\n"
    plan = plan_trials(parse_spec(GOOD + targets).spec)
    assert {t.config["goal"] for t in plan.trials} == set(goals)
    assert {tuple(t.params["goal"]) for t in plan.trials} == set(goals)
    tpe = parse_spec(GOOD.replace("algorithm: grid", "algorithm: tpe, num_samples: 8") + targets).spec
    space = DefineByRun(tpe)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    seen = {TrialEntry.from_tune(space(study.ask())).config["goal"] for _ in range(16)}
    assert seen == set(goals)


def test_the_plan_is_made_once_and_each_config_validated_once(monkeypatch):
    """Loading a spec plans its trials and validates each config once; the dry run and the runner read that plan
    (nothing plans or validates again)."""
    from geoadapt.commands import sweep as sweep_command
    from geoadapt.sweep.spec import plan as plan_module

    calls = {"plan": 0, "validate": 0}
    real_plan, real_validate = plan_module.plan_trials, TrialConfig.model_validate

    def counting_plan(*args, **kwargs):
        calls["plan"] += 1
        return real_plan(*args, **kwargs)

    def counting_validate(*args, **kwargs):
        calls["validate"] += 1
        return real_validate(*args, **kwargs)

    monkeypatch.setattr(plan_module, "plan_trials", counting_plan)
    monkeypatch.setattr(TrialConfig, "model_validate", counting_validate)
    loaded = load_spec(ROOT / "sweeps" / "example.yaml")
    doc = sweep_command._dry_run(loaded, 3)
    assert calls == {"plan": 1, "validate": 6} and loaded.plan.total == doc["trials"] == 6
    assert [f["key"] for f in doc["first"]] == [t.key for t in loaded.plan.trials[:3]]


@pytest.mark.parametrize("case", sorted(BAD_SPECS))
def test_malformed_spec_exits_2_naming_the_field(case, tmp_path, capsys):
    text, expected = BAD_SPECS[case]
    path = _write(tmp_path, case, text)
    rc = main(["sweep", "run", str(path), "--dry-run"])
    out, err = capsys.readouterr()
    assert rc == 2, (case, out, err)
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert str(path) in lines[0]
    for fragment in expected:
        assert fragment in lines[0], (case, lines[0])


def test_missing_spec_file(tmp_path, capsys):
    rc = main(["sweep", "run", str(tmp_path / "nope.yaml"), "--dry-run"])
    err = capsys.readouterr().err
    assert rc == 2 and "nope.yaml" in err and "not found" in err and len(err.strip().splitlines()) == 1


def test_malformed_specs_start_no_ray_and_no_mlflow(tmp_path):
    """A fresh process: bad specs (with and without --dry-run) stop before Ray or MLflow is even imported."""
    paths = [_write(tmp_path, c, BAD_SPECS[c][0]) for c in ("unknown_class", "epsilon_without_hysteresis", "cycle")]
    script = textwrap.dedent(f"""
        import contextlib, io, json, sys
        from geoadapt.cli import main
        out = []
        for p, extra in zip({[str(p) for p in paths]!r}, ([], ["--dry-run"], [])):
            err = io.StringIO()
            with contextlib.redirect_stderr(err):
                rc = main(["sweep", "run", p, *extra])
            out.append([rc, err.getvalue()])
        print(json.dumps({{"results": out, "ray": "ray" in sys.modules, "mlflow": "mlflow" in sys.modules}}))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert [rc for rc, _ in doc["results"]] == [2, 2, 2]
    assert all("Traceback" not in e and len(e.strip().splitlines()) == 1 for _, e in doc["results"])
    assert doc["ray"] is False and doc["mlflow"] is False
    assert not (tmp_path / "sweep_runs").exists() and not (tmp_path / "mlflow.db").exists()


def test_example_spec_validates_and_plans():
    loaded = load_spec(ROOT / "sweeps" / "example.yaml")
    plan = plan_trials(loaded.spec)
    # obs_align x {cem, sgd} + hard_switch x {cem, sgd} x epsilon {0, 0.3}
    assert len(plan.trials) == 6
    for t in plan.trials:
        cfg = TrialConfig(**t.config)
        assert (cfg.epsilon is not None) == (cfg.target_class == "hard_switch")
    assert len({t.key for t in plan.trials}) == 6
    assert len({json.dumps(t.config, sort_keys=True) for t in plan.trials}) == 6


def test_conditional_grid_branches_only_where_it_holds():
    text = GOOD + "  epsilon: {grid: [0.0, 0.1, 0.2], when: {target_class: hard_switch}}\n" \
                  "  alpha: {grid: [0.5, 0.9], when: {target_class: hard_switch, optimiser: sgd}}\n"
    plan = plan_trials(parse_spec(text).spec)
    by_class = {}
    for t in plan.trials:
        by_class.setdefault((t.config["target_class"], t.config["optimiser"]), []).append(t.config)
    assert len(by_class[("obs_align", "cem")]) == 1 and "epsilon" not in by_class[("obs_align", "cem")][0]
    assert len(by_class[("hard_switch", "cem")]) == 3
    assert all("alpha" not in c for c in by_class[("hard_switch", "cem")])
    assert len(by_class[("hard_switch", "sgd")]) == 6
    assert len(plan.trials) == 1 + 1 + 3 + 6


def test_pairs_that_do_not_apply_are_skipped_not_run():
    text = ("name: t\nfixed: {demo_timesteps: 100, eval_episodes: 4}\nspace:\n"
            "  target_class: {grid: [obs_align, scratch]}\n  optimiser: {grid: [cem, bc]}\n")
    plan = plan_trials(parse_spec(text).spec)
    pairs = {(t.config["target_class"], t.config["optimiser"]) for t in plan.trials}
    assert pairs == {("obs_align", "cem"), ("obs_align", "bc"), ("scratch", "bc")}
    assert len(plan.skipped) == 1 and "scratch x cem" in next(iter(plan.skipped))
    assert pair_reason("scratch", "cem") is not None


def test_repeats_expand_seeds():
    plan = plan_trials(parse_spec(GOOD + "repeats: 3\n").spec)
    assert len(plan.trials) == 12
    seeds = sorted(t.config["seed"] for t in plan.trials if t.config["target_class"] == "obs_align"
                   and t.config["optimiser"] == "cem")
    assert seeds == [0, 1, 2]


def test_random_search_is_seeded_and_respects_bounds():
    text = (GOOD.replace("search: {algorithm: grid}", "search: {algorithm: random, num_samples: 4, seed: 7}")
            + "  optim.lr: {loguniform: [1.0e-3, 1.0e-1], when: {optimiser: sgd}}\n"
            + "  demo_timesteps: {randint: [50, 60]}\n")
    fixed = text.replace("demo_timesteps: 100, ", "")
    a = plan_trials(parse_spec(fixed).spec)
    b = plan_trials(parse_spec(fixed).spec)
    assert [t.config for t in a.trials] == [t.config for t in b.trials]
    assert len(a.trials) == 4 * 4
    for t in a.trials:
        assert 50 <= t.config["demo_timesteps"] <= 60
        if t.config["optimiser"] == "sgd":
            assert 1e-3 <= t.config["optim"]["lr"] <= 1e-1
        else:
            assert "lr" not in t.config.get("optim", {})
    other = plan_trials(parse_spec(fixed.replace("seed: 7", "seed: 8")).spec)
    assert [t.config for t in other.trials] != [t.config for t in a.trials]


def test_define_by_run_samples_valid_conditional_configs():
    text = ("name: t\nfixed: {demo_timesteps: 100, eval_episodes: 4}\nspace:\n"
            "  target_class: {choice: [obs_align, hard_switch, scratch]}\n"
            "  optimiser: {grid: [cem, sgd]}\n"
            "  epsilon: {uniform: [0.0, 0.5], when: {target_class: hard_switch}}\n"
            "  optim.lr: {loguniform: [1.0e-3, 1.0e-1], when: {optimiser: sgd}}\n"
            "search: {algorithm: tpe, num_samples: 30}\n")
    spec = parse_spec(text).spec
    space = DefineByRun(spec)
    assert ("scratch", "cem") not in space.pairs and ("scratch", "sgd") in space.pairs
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=0))
    seen = set()
    for _ in range(30):
        trial = study.ask()
        cfg = TrialEntry.from_tune(space(trial)).config
        TrialConfig(**cfg)
        seen.add((cfg["target_class"], cfg["optimiser"]))
        assert ("epsilon" in cfg) == (cfg["target_class"] == "hard_switch")
        assert ("lr" in cfg.get("optim", {})) == (cfg["optimiser"] == "sgd")
        assert PAIR in trial.params
        study.tell(trial, 0.0)
    assert ("scratch", "cem") not in seen and len(seen) >= 3


def test_dry_run_prints_count_and_first_configs(capsys):
    rc = main(["sweep", "run", str(ROOT / "sweeps" / "example.yaml"), "--dry-run", "--show", "2"])
    doc = json.loads(capsys.readouterr().out)
    assert rc == 0 and doc["trials"] == 6 and len(doc["first"]) == 2
    assert doc["first"][0]["config"]["target_class"] == "obs_align"


def test_spec_error_is_a_usage_error():
    with pytest.raises(SpecError, match="name"):
        parse_spec("fixed: {target_class: obs_align, optimiser: cem}\n")


def test_existing_sweep_and_unknown_resume_exit_2(tmp_path, capsys, monkeypatch):
    """A sweep name already used stops before anything starts (resume it instead); resume of no sweep too."""
    monkeypatch.chdir(tmp_path)
    spec = _write(tmp_path, "again", GOOD.replace("name: t", "name: again"))
    (tmp_path / "sweep_runs" / "again").mkdir(parents=True)
    (tmp_path / "sweep_runs" / "again" / "sweep.json").write_text("{}")
    assert main(["sweep", "run", str(spec)]) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and "geoadapt sweep resume" in err and len(err.strip().splitlines()) == 1
    assert main(["sweep", "resume", "nosuch"]) == 2
    err = capsys.readouterr().err
    assert "nosuch" in err and "not a sweep directory" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "mlflow.db").exists()


CROSSED = """\
name: t
targets: [[15, 26], [-18, 18]]
configs:
  - {target_class: obs_align, optimiser: cem}
  - {target_class: scratch, optimiser: ppo, env_steps: 1000}
space:
  demo_episodes: {grid: [1, 2], when: {optimiser: cem}}
  env: {grid: [{}, {friction: 0.4, mass: 1800}, {steer_gain: -1}]}
  eval_env: {grid: [{}, {start_radius: 15}], when: {env: {}}}
"""


def test_configs_are_crossed_with_the_space_and_whole_env_mappings_are_grid_values():
    """A ``space`` beside ``configs`` is crossed with every config (its ``when`` may name what a config sets); a
    whole ``env`` mapping is one grid value (settings that vary together), and a ``when`` may hold on one."""
    plan = plan_trials(parse_spec(CROSSED).spec)
    cells = [(c["target_class"], c["optimiser"], c["goal"], c.get("demo_episodes"), json.dumps(c["env"]),
              json.dumps(c.get("eval_env")))
             for c in (t.config for t in plan.trials)]
    assert len(cells) == len(set(cells)) == 2 * (2 * 4 + 4)  # goals x (cem: sizes x conditions + ppo: conditions)
    assert {(t.config["optimiser"], t.config.get("demo_episodes")) for t in plan.trials} == {
        ("cem", 1), ("cem", 2), ("ppo", None)}
    envs = {(json.dumps(t.config["env"], sort_keys=True), json.dumps(t.config.get("eval_env"), sort_keys=True))
            for t in plan.trials}
    assert envs == {("{}", "{}"), ("{}", '{"start_radius": 15}'), ('{"friction": 0.4, "mass": 1800}', "null"),
                    ('{"steer_gain": -1}', "null")}
    friction = next(t for t in plan.trials if t.config["env"].get("friction") == 0.4)
    assert TrialConfig.model_validate(friction.config).env == {"friction": 0.4, "mass": 1800}
    assert "env=friction:0.4,mass:1800" in friction.name and "ppo" in plan.trials[-1].name
    # a mapping merges over the fixed settings; under Optuna it is one categorical, mapped back exactly
    fixed = CROSSED.replace("configs:", "fixed: {env: {max_episode_steps: 300}}\nconfigs:")
    assert {t.config["env"].get("max_episode_steps") for t in plan_trials(parse_spec(fixed).spec).trials} == {300}
    tpe = parse_spec("name: t\nfixed: {target_class: obs_align, optimiser: cem}\n"
                     "space:\n  env: {choice: [{}, {friction: 0.4, mass: 1800}]}\n"
                     "search: {algorithm: tpe, num_samples: 4}\n").spec
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    seen = {json.dumps(TrialEntry.from_tune(DefineByRun(tpe)(study.ask())).config["env"], sort_keys=True)
            for _ in range(16)}
    assert seen == {"{}", '{"friction": 0.4, "mass": 1800}'}


def test_explicit_configs_and_seed_groups_plan():
    text = ("name: t\nfixed: {target_class: hard_switch, optimiser: sgd, demo_timesteps: 100}\n"
            "targets: [[10, 20]]\nconfigs:\n  - {epsilon: 0.1, iterations: 2}\n  - {epsilon: 0.3, optim: {lr: 0.01}}\n"
            "seeds: {per_trial: 3, aggregate: iqm}\n")
    spec = parse_spec(text).spec
    plan = plan_trials(spec)
    assert [t.config.get("epsilon") for t in plan.trials] == [0.1, 0.3]  # one trial per config: seeds inside it
    assert plan.trials[1].config["optim"] == {"lr": 0.01} and plan.trials[0].config["goal"] == (10.0, 20.0)
    assert spec.seeds_per_trial == 3 and spec.aggregate == "iqm" and spec.metric_reduction == "last"
    assert "epsilon=0.1" in plan.trials[0].name
    # repeats under model-based search are a seed group of means (one Optuna value per config)
    tpe = parse_spec(GOOD.replace("algorithm: grid", "algorithm: tpe, num_samples: 2") + "repeats: 2\n").spec
    assert tpe.seeds_per_trial == 2 and tpe.aggregate == "mean"
    assert parse_spec(GOOD + "repeats: 2\n").spec.seeds_per_trial == 1  # plain repeats: a trial per seed


@pytest.mark.parametrize("name", sorted(p.stem for p in (ROOT / "geoadapt" / "sweeps").glob("*.yaml")))
def test_every_shipped_spec_loads_and_plans(name):
    """Each spec under sweeps/ is a valid spec whose trials validate (what `geoadapt sweep run NAME` runs)."""
    from geoadapt.sweep.spec.load import shipped_specs, spec_path

    assert name in shipped_specs()
    loaded = load_spec(spec_path(name))
    assert loaded.spec.name and loaded.plan.total > 0
