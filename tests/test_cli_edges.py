"""The CLI's edges, each one line and exit 2 (or the right output), no traceback, nothing written: "did you mean"
for flags, spec keys and names; ``--version``; goals outside the task's workspace; value errors in the project's
words; ``--storage`` where the help says so; text by default and ``--json`` for ``sweep list | status | cancel``;
``rollout --run-id`` of a sweep's parent run; ``sweep run`` of an existing name with a changed spec."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from geoadapt.sweep.spec import SpecError, parse_spec
from geoadapt.sweep.tracking.directory import DONE_DIR, SWEEP_FILE

SPEC = ("name: edges\nsearch: {algorithm: grid}\nspace:\n  demo_timesteps: {grid: [500]}\n"
        "fixed:\n  target_class: obs_align\n  optimiser: cem\n")


def _one_line(proc, needle: str) -> str:
    """The one error line of a refused command (exit 2, no traceback, nothing on stdout)."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert needle in proc.stderr, proc.stderr
    assert proc.stdout == "", proc.stdout
    return proc.stderr.strip()


# -- did you mean: flags -------------------------------------------------------------------------------------------
@pytest.mark.exact
def test_a_mistyped_flag_is_offered_the_close_one(cli_in_process, tmp_path):
    # behind a required flag it leaves missing: the mistyped flag is the cause, and is named
    proc = cli_in_process(["adapt", "--target-class", "obs_align", "--optimizer", "cem"], cwd=tmp_path)
    _one_line(proc, "geoadapt adapt: error: unrecognized argument --optimizer; did you mean --optimiser?")
    # with every required flag given: argparse's "unrecognized arguments" path
    proc = cli_in_process(["adapt", "--target-class", "obs_align", "--optimiser", "cem", "--jsn"])
    _one_line(proc, "unrecognized argument --jsn; did you mean --json?")
    proc = cli_in_process(["sweep", "list", "--jsno"])
    _one_line(proc, "geoadapt sweep list: error: unrecognized argument --jsno; did you mean --json?")
    # nothing close: argparse's own words
    proc = cli_in_process(["sweep", "list", "--zzz"])
    _one_line(proc, "geoadapt sweep list: error: unrecognized arguments: --zzz")
    assert not list(tmp_path.iterdir())  # nothing written


@pytest.mark.exact
def test_a_mistyped_subcommand_or_choice_is_offered_the_close_one(cli_in_process):
    _one_line(cli_in_process(["sweep", "stats"]), "invalid choice: 'stats' (choose from 'run', ")
    _one_line(cli_in_process(["sweep", "stats"]), "; did you mean 'status'?")
    _one_line(cli_in_process(["adaptt"]), "; did you mean 'adapt'?")
    _one_line(cli_in_process(["adapt", "--target-class", "obs_align", "--optimiser", "cem", "--selection", "trian"]),
              "argument --selection: invalid choice: 'trian' (choose from 'states', 'train', 'held_out', 'cross_val'); "
              "did you mean 'train'?")


# -- --version -----------------------------------------------------------------------------------------------------
@pytest.mark.exact
def test_version_prints_the_package_version(cli_in_process):
    from geoadapt.version import code_version

    proc = cli_in_process(["--version"])
    assert proc.returncode == 0 and proc.stderr == ""
    version = code_version()
    assert proc.stdout.startswith(f"geoadapt {version.package}"), proc.stdout
    assert len(proc.stdout.strip().splitlines()) == 1
    if version.commit is not None:
        assert version.commit in proc.stdout


# -- did you mean: spec keys and names -------------------------------------------------------------------------------
def _spec_error(text: str) -> str:
    with pytest.raises(SpecError) as info:
        parse_spec(text, Path("s.yaml"))
    message = str(info.value)
    assert len(message.splitlines()) == 1, message
    return message


@pytest.mark.exact
def test_a_mistyped_spec_key_is_offered_the_close_one():
    assert _spec_error(SPEC.replace("search:", "serach:")) == "s.yaml: serach (line 2): unknown key; did you mean " \
                                                              "'search'?"
    assert _spec_error(SPEC.replace("{algorithm: grid}", "{algorithm: grid, num_sample: 2}")).endswith(
        "search.num_sample (line 2): unknown key; did you mean 'num_samples'?")
    assert _spec_error(SPEC.replace("{grid: [500]}", "{grdi: [500]}")).endswith(
        "space.demo_timesteps.grdi (line 4): unknown key; did you mean 'grid'?")
    assert _spec_error(SPEC.replace("{algorithm: grid}", "{algorithm: gird}")).endswith("; did you mean 'grid'?")
    # trial fields, in fixed and in the space
    assert _spec_error(SPEC.replace("optimiser: cem", "optimizer: cem")).endswith(
        "; did you mean 'optimiser'?")
    assert "fixed.optimizer (line 7): unknown trial field" in _spec_error(SPEC.replace("optimiser:", "optimizer:"))
    assert _spec_error(SPEC.replace("demo_timesteps:", "demo_timestep:")).endswith("; did you mean 'demo_timesteps'?")
    # nothing close: no guess
    assert "did you mean" not in _spec_error(SPEC + "zzzzzz: 1\n")


@pytest.mark.exact
def test_a_mistyped_name_in_a_spec_is_offered_the_registered_one():
    message = _spec_error(SPEC.replace("optimiser: cem", "optimiser: cme"))
    assert message == "s.yaml: fixed.optimiser (line 7): unknown optimiser 'cme' (known: cem, sgd, bc, awr, ppo); " \
                      "did you mean 'cem'?"
    assert _spec_error(SPEC.replace("obs_align", "obs_algn")).endswith("; did you mean 'obs_align'?")
    assert _spec_error(SPEC + "task: cargol\n").endswith("; did you mean 'cargoal'?")
    grid = SPEC.replace("  optimiser: cem\n", "").replace("{grid: [500]}",
                                                        "{grid: [500]}\n  optimiser: {grid: [cem, sdg]}")
    assert "space.optimiser.grid[1] (line 5): unknown optimiser 'sdg'" in _spec_error(grid)
    assert _spec_error(grid).endswith("; did you mean 'sgd'?")


@pytest.mark.exact
def test_a_mistyped_name_on_the_command_line_is_offered_the_registered_one(cli_in_process, tmp_path):
    adapt = ["adapt", "--target-class", "obs_align", "--optimiser", "cem"]
    _one_line(cli_in_process(["adapt", "--target-class", "obs_align", "--optimiser", "cme"], cwd=tmp_path),
              "error: --optimiser: unknown optimiser 'cme' (known: cem, sgd, bc, awr, ppo); did you mean 'cem'?")
    _one_line(cli_in_process(["adapt", "--target-class", "obs_algn", "--optimiser", "cem"]),
              "error: --target-class: unknown target class 'obs_algn' (known: ")
    _one_line(cli_in_process(["adapt", "--target-class", "obs_algn", "--optimiser", "cem"]),
              "did you mean 'obs_align'?")
    _one_line(cli_in_process([*adapt, "--task", "cargol"]), "--task: unknown task 'cargol'")
    _one_line(cli_in_process([*adapt, "--task", "cargol"]), "; did you mean 'cargoal'?")
    _one_line(cli_in_process(["evaluate", "--task", "sawyer_rech"]), "error: --task: unknown task 'sawyer_rech'")
    _one_line(cli_in_process([*adapt, "--env", "fricton=0.3"]), "unknown parameter 'fricton'")
    _one_line(cli_in_process([*adapt, "--env", "fricton=0.3"]), "; did you mean 'friction'?")
    _one_line(cli_in_process([*adapt, "--optim", "popultion=3"]), "optim.popultion: unknown setting of cem (known: ")
    _one_line(cli_in_process([*adapt, "--optim", "popultion=3"]), "; did you mean 'population'?")
    assert not list(tmp_path.iterdir())


@pytest.mark.exact
def test_did_you_mean_offers_only_a_close_name():
    from geoadapt.suggest import closest, name_hint, with_hint

    assert closest("--optimizer", ["--optimiser", "--optim", "--seed"]) == "--optimiser"
    assert closest("zzz", ["cem", "sgd"]) is None and closest(3, ["cem"]) is None
    assert name_hint("optimiser", "cme") == "; did you mean 'cem'?"
    assert name_hint("optimiser", "cem") == "" and name_hint("task", "pkg.mod:Task") == ""
    assert name_hint("target_class", "obs_algn") == "; did you mean 'obs_align'?"
    assert name_hint("task", "sawyer") == "; did you mean 'sawyer_reach'?"
    message = "unknown task 'cargol' (known: cargoal, sawyer_reach; or module:Class)"
    assert with_hint(message) == message + "; did you mean 'cargoal'?"
    assert with_hint(with_hint(message)) == with_hint(message)  # once
    assert with_hint("unknown task 'qqqq' (known: cargoal, sawyer_reach; or module:Class)").endswith("module:Class)")


# -- goals in the task's workspace ----------------------------------------------------------------------------------
@pytest.mark.exact
def test_a_goal_outside_the_arena_is_refused_before_any_work(cli_in_process, tmp_path):
    import time

    from geoadapt.envs.cargoal import ARENA_HALF_SIZE
    from geoadapt.tasks import get_task

    arena = "outside CarGoal's arena (|x|, |y| <= 50 m)"
    assert ARENA_HALF_SIZE == 50.0 == get_task("cargoal").make_env().unwrapped.arena_half_size
    start = time.monotonic()
    out = tmp_path / "a"
    proc = cli_in_process(["adapt", "--target-class", "obs_align", "--optimiser", "cem", "--goal", "500,500",
                           "--artifacts", str(out)], cwd=tmp_path)
    _one_line(proc, f"geoadapt adapt: error: --goal: goal (500, 500) is {arena}")
    assert time.monotonic() - start < 5.0 and not out.exists()  # before any work
    _one_line(cli_in_process(["evaluate", "--goal", "0,-50.5"]), "--goal: goal (0, -50.5) is outside")
    _one_line(cli_in_process(["demos", "--goal", "-60,0", "--timesteps", "10", "--out", str(tmp_path / "d.npz")]),
              "--goal: goal (-60, 0) is outside")
    _one_line(cli_in_process(["pretrain", "--goals", "30,0", "0,51", "--out", str(tmp_path / "s")]),
              "--goals: goal (0, 51) is outside")
    assert _spec_error(SPEC + "targets: [[21.2, 21.2], [500, 500]]\n").endswith(
        f"targets[1] (line 8): goal (500, 500) is {arena}: the car could never reach it")
    # the edge and every shipped goal are inside
    task = get_task("cargoal")
    for goal in [(50.0, -50.0), task.target_goal, *task.base_goals]:
        assert task.check_goal(goal) == tuple(goal)
    assert sorted(p.name for p in tmp_path.iterdir()) == []


# -- value errors in the project's words ----------------------------------------------------------------------------
@pytest.mark.exact
def test_a_task_parameter_that_is_not_a_number_is_one_line_in_the_projects_words(cli_in_process):
    adapt = ["adapt", "--target-class", "obs_align", "--optimiser", "cem"]
    line = _one_line(cli_in_process([*adapt, "--env", "friction=abc"]), "--env friction: must be a number, got 'abc'")
    assert "pydantic" not in line and "Input should" not in line and "float" not in line
    _one_line(cli_in_process([*adapt, "--eval-env", "mass=heavy"]), "--eval-env mass: must be a number, got 'heavy'")
    _one_line(cli_in_process([*adapt, "--env", "friction=true"]), "--env friction: must be a number, got 'true'")
    _one_line(cli_in_process(["evaluate", "--env", "friction=abc"]), "--env friction: must be a number, got 'abc'")
    _one_line(cli_in_process(["rollout", "--artifacts", "x", "--env", "mass=1e"]), "--env mass: must be a number")
    # a number out of range: the task's own words, labelled once
    line = _one_line(cli_in_process([*adapt, "--eval-env", "friction=-1"]),
                     "error: --eval-env: parameter 'friction' should be greater than 0, got -1")
    assert "eval_env:" not in line


@pytest.mark.exact
def test_a_spec_task_parameter_that_is_not_a_number_is_named_where_it_is_set():
    fixed = SPEC + "  env: {friction: abc}\n"
    assert _spec_error(fixed) == "s.yaml: fixed.env.friction (line 8): must be a number (a task parameter), got 'abc'"
    assert _spec_error(SPEC + "  eval_env: {mass: true}\n").endswith("fixed.eval_env.mass (line 8): must be a number "
                                                                       "(a task parameter), got True")
    searched = SPEC.replace("  demo_timesteps: {grid: [500]}", "  env.friction: {grid: [0.3, abc]}")
    assert _spec_error(searched).endswith("space.env.friction.grid[1] (line 4): must be a number (a task parameter), "
                                          "got 'abc'")
    whole = SPEC.replace("  demo_timesteps: {grid: [500]}", "  env: {grid: [{}, {friction: abc}]}")
    assert "space.env.grid[1].friction (line 4): must be a number" in _spec_error(whole)
    configs = SPEC.replace("space:\n  demo_timesteps: {grid: [500]}\n", "configs:\n  - {env.friction: 0.3}\n"
                           "  - {eval_env: {mass: heavy}}\n")
    assert "configs[1].eval_env.mass (line 5): must be a number (a task parameter), got 'heavy'" in \
        _spec_error(configs)
    assert "Input should" not in _spec_error(fixed)


# -- --storage where the help says so -------------------------------------------------------------------------------
def _recorded_sweep(root: Path, name: str, spec_text: str, value: float | None = None) -> Path:
    """A sweep directory as a driver leaves it (``sweep.json``; with ``value``, one finished trial)."""
    sweep_dir = root / name
    (sweep_dir / DONE_DIR).mkdir(parents=True)
    meta = {"name": name, "spec_text": spec_text, "spec_path": "", "tracking_uri": "sqlite:///nowhere.db",
            "metric": "eval/success_rate", "mode": "max", "trials": 1, "provenance": {"git_commit": "abc"}}
    (sweep_dir / SWEEP_FILE).write_text(json.dumps(meta))
    if value is not None:
        record = {"config": {"target_class": "obs_align", "optimiser": "cem", "demo_timesteps": 500},
                  "metrics": {"eval/success_rate": value}, "name": "obs_align-cem-s0", "step": 1}
        (sweep_dir / DONE_DIR / "t0000-a.json").write_text(json.dumps(record))
    return sweep_dir


@pytest.mark.exact
def test_every_sweep_action_whose_help_names_storage_takes_it():
    from geoadapt.cli import build_parser

    sweep = build_parser()._subparsers._group_actions[0].choices["sweep"]
    actions = sweep._subparsers._group_actions[0].choices
    for name, parser in actions.items():
        mentions = "--storage" in parser.format_help().replace("[--storage DIR]", "")
        assert mentions == ("--storage" in parser._option_string_actions), name
    assert {"best", "diff"} <= {n for n, p in actions.items() if "--storage" in p._option_string_actions}


@pytest.mark.exact
def test_best_and_diff_find_sweeps_by_name_under_storage(cli_in_process, tmp_path):
    root = tmp_path / "runs"
    _recorded_sweep(root, "a", SPEC.replace("name: edges", "name: a"), value=0.8)
    _recorded_sweep(root, "b", SPEC.replace("name: edges", "name: b").replace("[500]", "[500, 1000]"))
    proc = cli_in_process(["sweep", "diff", "a", "b", "--storage", str(root)], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "  name: a -> b" in proc.stdout and "  space.demo_timesteps.grid: [500] -> [500,1000]" in proc.stdout
    doc = json.loads(cli_in_process(["sweep", "diff", "a", "b", "--storage", str(root), "--json"]).stdout)
    assert doc["spec"]["name"] == ["a", "b"]
    proc = cli_in_process(["sweep", "best", "a", "--storage", str(root), "--out", str(tmp_path / "best.yaml")])
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["configs"][0]["value"] == 0.8 and (tmp_path / "best.yaml").is_file()
    # without --storage, a name is looked up under ./sweep_runs and the message says so
    _one_line(cli_in_process(["sweep", "best", "a"]), "a: not a sweep directory or the name of one under ./sweep_runs")
    _one_line(cli_in_process(["sweep", "diff", "a", "b"]), "under ./sweep_runs")


# -- text by default, --json for machines -----------------------------------------------------------------------------
@pytest.mark.exact
def test_list_status_and_cancel_print_text_and_json_on_request(cli_in_process, tmp_path):
    from test_sweep_manage import _fake_sweep, _hold

    sweep_dir = _fake_sweep(tmp_path, "c", 4, {"a": "FINISHED", "b": "RUNNING"})
    storage = ["--storage", str(tmp_path)]
    for action, args in (("list", []), ("status", ["c"]), ("cancel", ["c", "--wait", "10"])):
        holder = _hold(sweep_dir)
        try:
            text = cli_in_process(["sweep", action, *args, *storage])
            assert text.returncode == 0 and text.stderr == "", (action, text.stderr)
            assert not text.stdout.lstrip().startswith(("{", "[")), (action, text.stdout)
            if action == "cancel":
                holder.wait(timeout=10)
                assert text.stdout.strip() == f"sweep c: stopped (its driver, pid {holder.pid}, exited on SIGINT); " \
                                              f"resume with: geoadapt sweep resume {sweep_dir}"
                holder = _hold(sweep_dir)
            machine = cli_in_process(["sweep", action, *args, *storage, "--json"])
            assert machine.returncode == 0, machine.stderr
            doc = json.loads(machine.stdout)
            assert isinstance(doc, list if action == "list" else dict)
            if action == "cancel":
                assert doc["pid"] == holder.pid and doc["stopped"] and doc["signal"] == "SIGINT"
        finally:
            holder.wait(timeout=10) if action == "cancel" else holder.kill()
            holder.wait(timeout=10)


# -- rollout of a sweep's parent run -----------------------------------------------------------------------------------
@pytest.mark.exact
def test_rollout_of_a_sweeps_parent_run_names_it_and_its_trial_runs(cli_in_process, new_mlflow_store, tmp_path):
    from mlflow.tracking import MlflowClient

    uri = new_mlflow_store(tmp_path / "mlflow.db")
    client = MlflowClient(tracking_uri=uri)
    exp = client.create_experiment("edges")
    # tagged as the sweep's tracker tags them (geoadapt.sweep.tracking.mlflow_runs.SweepTracker)
    parent = client.create_run(exp, run_name="edges", tags={"geoadapt.role": "sweep", "geoadapt.sweep": "edges"})
    pid = parent.info.run_id
    trials = [client.create_run(exp, run_name=f"obs_align-cem-s{i}", tags={"geoadapt.role": "trial",
                                                                          "mlflow.parentRunId": pid}).info.run_id
              for i in range(2)]
    line = _one_line(cli_in_process(["rollout", "--run-id", pid, "--tracking-uri", uri], cwd=tmp_path),
                     f"geoadapt rollout: error: --run-id {pid}: this is the sweep's parent run of 'edges', which "
                     "holds no adapter (its trials are its child runs: ")
    assert f"{trials[0]} (obs_align-cem-s0), {trials[1]} (obs_align-cem-s1)); pass one of those" in line
    assert "download" not in line.lower()
    # a run that is not there says so
    _one_line(cli_in_process(["rollout", "--run-id", "0" * 32, "--tracking-uri", uri]),
              f"--run-id {'0' * 32}: no such run at {uri}")


# -- sweep run of an existing name -----------------------------------------------------------------------------------
@pytest.mark.exact
def test_sweep_run_of_an_existing_name_with_a_changed_spec_says_what_differs(cli_in_process, tmp_path):
    sweep_dir = _recorded_sweep(tmp_path / "sweep_runs", "edges", SPEC)
    before = (sweep_dir / SWEEP_FILE).read_text()
    changed = tmp_path / "changed.yaml"
    changed.write_text(SPEC.replace("[500]", "[500, 1000]") + "  eval_episodes: 7\n")
    line = _one_line(cli_in_process(["sweep", "run", str(changed)], cwd=tmp_path),
                     f"geoadapt sweep: error: sweep 'edges' already exists at {sweep_dir} with another spec (2 fields "
                     "differ: fixed.eval_episodes: <absent> -> 7; space.demo_timesteps.grid: [500] -> [500,1000]): ")
    assert line.endswith(f"resume it with `geoadapt sweep resume {sweep_dir}` (its recorded spec), or give this "
                         "spec another name (its name:, or --set name=NEW) to run it as a new sweep")
    same = tmp_path / "same.yaml"
    same.write_text("# the same spec, commented\n" + SPEC)
    _one_line(cli_in_process(["sweep", "run", str(same)]), f"sweep 'edges' already exists at {sweep_dir} with this "
              f"same spec: resume it with `geoadapt sweep resume {sweep_dir}`, or give the spec another name")
    # under another storage root the name is free: the dry run plans it
    assert cli_in_process(["sweep", "run", str(changed), "--storage", str(tmp_path / "other"), "--dry-run"]
                          ).returncode == 0
    assert (sweep_dir / SWEEP_FILE).read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["changed.yaml", "same.yaml", "sweep_runs"]
