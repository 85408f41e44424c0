"""``geoadapt bench trial`` on a tiny spec: one trial per kind, the one of the largest data budget, run in process
under the profiler; its phases are the trial's own parts and add up to its wall time, and bad arguments are one
line and exit 2."""

import json

import pytest

from geoadapt.bench.trial import PHASES, kinds
from geoadapt.sweep.spec import parse_spec

pytestmark = pytest.mark.smoke

SPEC = """\
name: bench-trial-tiny
space:
  target_class: {grid: [obs_align, action_align]}
  optimiser: {grid: [bc, sgd]}
  demo_timesteps: {grid: [40, 80]}
fixed: {iterations: 3, eval_episodes: 2, selection: train}
"""


def test_a_kind_is_profiled_by_its_trial_of_the_largest_budget():
    planned = list(parse_spec(SPEC).plan.trials)
    found = kinds(planned, ["optimiser"])
    assert list(found) == ["bc", "sgd"]
    for kind, (entry, count) in found.items():
        assert count == 4 and entry.params["optimiser"] == kind and entry.params["demo_timesteps"] == 80
    by_two = kinds(planned, ["target_class", "optimiser"])
    assert sorted(by_two) == ["action_align+bc", "action_align+sgd", "obs_align+bc", "obs_align+sgd"]
    assert all(count == 2 for _, count in by_two.values())


def test_the_phases_of_a_profiled_trial_add_up_to_its_wall_time(cli_in_process, tmp_path):
    spec = tmp_path / "tiny.yaml"
    spec.write_text(SPEC)
    proc = cli_in_process(["bench", "trial", "--spec", str(spec), "--only", "sgd", "--json"])
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["by"] == ["optimiser"] and list(result["kinds"]) == ["sgd"]
    sgd = result["kinds"]["sgd"]
    assert sgd["trials_of_kind"] == 4 and sgd["trial_metrics"]["data/demo_timesteps"] == 80
    phases = sgd["phases"]
    assert set(phases) == {*PHASES, "other"} and all(v >= 0 for v in phases.values())
    assert sum(phases.values()) == pytest.approx(sgd["wall_s"], rel=1e-6)
    assert phases["fit"] > 0 and phases["demos"] > 0 and phases["evaluation"] > 0
    assert phases["other"] < 0.5 * sgd["wall_s"]  # the named phases cover the trial
    assert sum(sgd["by_package"].values()) <= sgd["wall_s"] * 1.05
    assert sgd["trial_metrics"]["time/fit_s"] <= sgd["wall_s"]


@pytest.mark.parametrize(("args", "message"), [
    (["--by", "optimizer"], "--by: not a trial field: optimizer; did you mean 'optimiser'?"),
    (["--only", "awr"], "--only: no trial of kind awr in"),
])
def test_bad_arguments_are_one_line_and_exit_2(cli_in_process, tmp_path, args, message):
    spec = tmp_path / "tiny.yaml"
    spec.write_text(SPEC)
    proc = cli_in_process(["bench", "trial", "--spec", str(spec), *args])
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in proc.stderr
