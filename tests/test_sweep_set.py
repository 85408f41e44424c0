"""``sweep run SPEC --set KEY=VALUE``: one value of a spec changed without copying its YAML, through the spec's own
loading and checks. Overrides change the plan (dotted keys, YAML values, lists, mappings made on the way, a key
that holds a dot); a bad key or value is one line naming the ``--set``, with "did you mean", exit 2; the dry run
shows the spec they made; the recorded text is that spec (it loads again to the same plan, which is what ``sweep
resume`` reads) and the parent run's note reruns it with its ``--set``. No Ray here."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from geoadapt.sweep.run.runner import sweep_note
from geoadapt.sweep.spec import SpecError, load_spec, parse_spec
from geoadapt.sweep.spec.overrides import parse_override

pytestmark = pytest.mark.exact

SPEC = """\
name: base
# a comment the recorded text drops
fixed: {target_class: obs_align, demo_timesteps: 100, iterations: 2, eval_episodes: 4}
space:
  optimiser: {grid: [cem, sgd]}
  optim.lr: {grid: [0.01], when: {optimiser: sgd}}
search: {algorithm: grid}
"""


@pytest.fixture
def spec_file(tmp_path: Path) -> Path:
    path = tmp_path / "base.yaml"
    path.write_text(SPEC)
    return path


def _configs(loaded) -> list[dict]:
    return [t.config for t in loaded.plan.trials]


def test_overrides_change_the_plan_through_the_one_loader(spec_file):
    plain = load_spec(spec_file)
    assert plain.overrides == () and plain.text == SPEC  # no --set: the file's own text, its hash unchanged
    loaded = load_spec(spec_file, ["fixed.eval_episodes=20", "name=qs20", "repeats=2", "fixed.prior=rigid",
                                   "space.optim.lr.grid=[0.1, 0.2]", "early_stopping.grace_period=2"])
    assert loaded.spec.name == "qs20" and loaded.spec.repeats == 2
    assert loaded.spec.early_stopping is not None and loaded.spec.early_stopping.grace_period == 2  # made on the way
    assert {c["eval_episodes"] for c in _configs(loaded)} == {20}
    # the key with a dot (optim.lr) matched where the spec has it: cem, then sgd at each lr, each on 2 seeds
    assert sorted((c.get("optim") or {}).get("lr", 0) for c in _configs(loaded)) == [0, 0, 0.1, 0.1, 0.2, 0.2]
    assert loaded.plan.total == 6 and plain.plan.total == 2
    assert loaded.overrides[0] == "fixed.eval_episodes=20" and loaded.hash != plain.hash
    assert parse_override("fixed.goal=[1, 2]").value == [1, 2]
    assert parse_override("a.b=true").value is True and parse_override("a=1.0e-3").value == 0.001
    assert parse_override("a=1e-3").value == "1e-3"  # YAML 1.1, as the file is read: an exponent wants a dot
    assert parse_override('space."optim.lr".grid=[1]').parts == ("space", "optim.lr", "grid")
    assert parse_override("name=").value is None and parse_override("x=a=b").value == "a=b"


def test_the_recorded_text_is_the_spec_the_overrides_made(spec_file):
    loaded = load_spec(spec_file, ["fixed.eval_episodes=20", "name=qs20"])
    assert loaded.text.startswith("# base.yaml with --set fixed.eval_episodes=20 --set name=qs20 ")
    doc = yaml.safe_load(loaded.text)
    assert doc["fixed"]["eval_episodes"] == 20 and doc["name"] == "qs20" and "drops" not in loaded.text
    again = parse_spec(loaded.text, spec_file)  # what sweep resume reads back from sweep.json
    assert again.spec == loaded.spec and again.hash == loaded.hash
    assert [(t.key, t.config) for t in again.plan.trials] == [(t.key, t.config) for t in loaded.plan.trials]
    note = sweep_note(load_spec(spec_file, ["fixed.eval_episodes=20", "description=two words"]))
    assert note.endswith(f"`geoadapt sweep run {spec_file.resolve()} --set fixed.eval_episodes=20 --set "
                         "'description=two words'`")


# --set -> what the one line must say
BAD = {
    "fixed.eval_epsiodes=20": ["--set fixed.eval_epsiodes=20: unknown trial field", "did you mean 'eval_episodes'?"],
    "serach.algorithm=tpe": ["--set serach.algorithm=tpe (serach): unknown key", "did you mean 'search'?"],
    "fixed.eval_episodes=many": ["--set fixed.eval_episodes=many: ", "integer"],
    "max_concurrent_trials=0": ["--set max_concurrent_trials=0: ", "greater than 0"],
    "search.algorithm=bayes": ["--set search.algorithm=bayes: ", "'bayes'"],
    "fixed.target_class=obs_alin": ["--set fixed.target_class=obs_alin: unknown target_class", "'obs_align'"],
    "space.optimiser.grid.5=sgd": ["--set space.optimiser.grid.5=sgd: space.optimiser.grid is a list of 2"],
    "name.first=x": ["--set name.first=x: name is str 'base', not a mapping"],
    "fixed": ["--set fixed: expected KEY=VALUE"],
    "fixed..x=1": ["--set fixed..x=1: 'fixed..x' is not a dotted key"],
    "fixed.iterations=[1": ["--set fixed.iterations=[1: the value is not YAML"],
    "fixed.a=[*x": ["--set fixed.a=[*x: the value is not YAML"],
}


@pytest.mark.parametrize("override", list(BAD))
def test_a_bad_override_is_one_line_naming_it_and_exit_2(override, spec_file, cli_in_process):
    done = cli_in_process(["sweep", "run", str(spec_file), "--set", override, "--dry-run"])
    assert done.returncode == 2 and done.stdout == "", done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    for part in BAD[override]:
        assert part in lines[0], lines[0]


def test_an_error_of_the_file_names_the_override_inside_it(spec_file):
    with pytest.raises(SpecError) as err:  # the file's line, and the --set that made the combination wrong
        load_spec(spec_file, ["search.algorithm=tpe"])
    assert str(err.value).startswith(f"{spec_file}: search (line 7; with --set search.algorithm=tpe): ")
    with pytest.raises(SpecError, match=r"--set fixed=\{iterations: 2, eval_epsiodes: 4\} \(fixed.eval_epsiodes\)"):
        load_spec(spec_file, ["fixed={iterations: 2, eval_epsiodes: 4}"])  # under a whole mapping given
    with pytest.raises(SpecError, match="more than 10000 nodes"):  # aliases of aliases in one value
        laughs = "[" + ", ".join(["*a"] * 100) + "]"
        parse_override(f"fixed.x={{a: &a {laughs}, b: &b [{', '.join(['*a'] * 100)}], c: [{', '.join(['*b'] * 100)}]}}")


def test_an_override_changes_one_place_of_a_spec_that_shares_a_mapping(tmp_path):
    path = tmp_path / "shared.yaml"  # the training env and one evaluation env are one mapping (a YAML alias)
    path.write_text("name: shared\nfixed: {target_class: obs_align, optimiser: sgd, iterations: 2, env: &e "
                    "{friction: 0.4}}\nspace:\n  eval_env: {grid: [*e, {}]}\n")
    loaded = load_spec(path, ["fixed.env.friction=0.5"])
    assert [(t.config["env"], t.config.get("eval_env")) for t in loaded.plan.trials] == [
        ({"friction": 0.5}, {"friction": 0.4}), ({"friction": 0.5}, {})]
    assert "&" not in loaded.text and "*e" not in loaded.text  # the recorded text holds no anchors


def test_the_dry_run_shows_the_spec_and_the_later_override_wins(spec_file, cli_in_process):
    done = cli_in_process(["sweep", "run", str(spec_file), "--set", "fixed.eval_episodes=20", "--set",
                           "fixed.eval_episodes=30", "--set", "name=other", "--dry-run", "--show", "1"])
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["sweep"] == "other" and out["set"] == ["fixed.eval_episodes=20", "fixed.eval_episodes=30",
                                                      "name=other"]
    assert out["spec"]["fixed"]["eval_episodes"] == 30 and out["first"][0]["config"]["eval_episodes"] == 30
    plain = json.loads(cli_in_process(["sweep", "run", str(spec_file), "--dry-run"]).stdout)
    assert plain["set"] == [] and "spec" not in plain
