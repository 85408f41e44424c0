"""Recorded demonstrations (geoadapt.demo_sources): Minari datasets made in the test with Minari's own
``create_dataset_from_buffers`` (no jax), geoadapt npz files and directories, a LeRobot v3 directory written with
pyarrow; the first episodes or timesteps; the checks against the task and the one-line errors of hostile and
broken recordings (exit 2, no traceback); ``geoadapt demos --format minari``; trials that learn from a recording
with and without a goal; the recording as the MLflow run's dataset input; a sweep spec's relative ``demo_source``
and its demo-size axis over one recording."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from adapt_fixtures import one_thread  # noqa: F401 (autouse fixture)
from recordings import PERSON_GOAL, minari_dataset, person_episode

from geoadapt.demo_sources import DemoSourceError, load_demo_source, resolve_source
from geoadapt.demo_sources.base import float_rows
from geoadapt.demos import generate_demos, load_demos, save_demos
from geoadapt.envs import ENV_ID
from geoadapt.tasks import get_task

BOX8 = gym.spaces.Box(-np.inf, np.inf, (8,), np.float32)
BOX3 = gym.spaces.Box(np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32))
ADAPT = ["adapt", "--target-class", "obs_align", "--optimiser", "cem"]


@pytest.fixture
def datasets(tmp_path, monkeypatch):
    """An empty Minari datasets root for the test (``MINARI_DATASETS_PATH``)."""
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


@pytest.fixture(scope="module")
def driven():
    """Three episodes a person drove to PERSON_GOAL (seeds 0, 1, 2)."""
    return [person_episode(PERSON_GOAL, seed) for seed in range(3)]


def _one_line_exit_2(proc: subprocess.CompletedProcess, *parts: str) -> str:
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for part in parts:
        assert part in err, (part, err)
    return err


# -- Minari: read with Minari's API ----------------------------------------------------------------------------
@pytest.mark.exact
def test_a_minari_dataset_reads_as_its_episodes_with_the_goal_its_env_names(datasets, driven):
    minari_dataset("person/drive-v0", driven, env=gym.make(ENV_ID, goal=PERSON_GOAL))
    demos = load_demo_source("minari:person/drive-v0", "cargoal")
    assert demos.num_episodes == 3 and len(demos) == sum(len(ep["actions"]) for ep in driven)
    first = driven[0]
    t = len(first["actions"])
    np.testing.assert_array_equal(demos.obs[:t], first["observations"][:-1].astype(np.float32))
    np.testing.assert_array_equal(demos.next_obs[:t], first["observations"][1:].astype(np.float32))
    np.testing.assert_array_equal(demos.actions[:t], first["actions"])
    assert demos.terminated[t - 1] and not demos.terminated[: t - 1].any()  # the person reached the goal
    assert demos.goal == PERSON_GOAL and demos.noise == 0.0
    assert demos.origin["format"] == "minari" and demos.origin["env"] == ENV_ID
    assert demos.origin["source"] == "minari:person/drive-v0" and demos.origin["clipped_actions"] == "0"
    assert importlib.util.find_spec("jax") is None  # Minari's DataCollector would need it: neither side does


@pytest.mark.exact
def test_the_first_episodes_or_timesteps_and_more_than_it_holds_is_one_line(datasets, driven):
    minari_dataset("person/take-v0", driven, env=gym.make(ENV_ID, goal=PERSON_GOAL))
    whole = load_demo_source("minari:person/take-v0", "cargoal")
    one = load_demo_source("minari:person/take-v0", "cargoal", episodes=1)
    assert one.num_episodes == 1 and len(one) == len(driven[0]["actions"])
    two = load_demo_source("minari:person/take-v0", "cargoal", episodes=2)
    np.testing.assert_array_equal(two.obs, whole.obs[: len(two)])
    cut = load_demo_source("minari:person/take-v0", "cargoal", timesteps=len(one) + 5)
    assert len(cut) == len(one) + 5 and cut.num_episodes == 2
    assert cut.truncated[-1] and not cut.terminated[-1]  # the second episode, cut
    np.testing.assert_array_equal(cut.actions, whole.actions[: len(cut)])
    with pytest.raises(DemoSourceError) as info:
        load_demo_source("minari:person/take-v0", "cargoal", episodes=4)
    assert str(info.value) == (f"minari:person/take-v0 holds {len(whole)} timesteps in 3 episode(s); demo_episodes "
                               "asks for 4")
    with pytest.raises(DemoSourceError, match=f"holds {len(whole)} timesteps.*demo_timesteps asks for 5000"):
        load_demo_source("minari:person/take-v0", "cargoal", timesteps=5000)


@pytest.mark.exact
def test_a_dataset_without_an_env_names_no_goal(datasets, driven):
    minari_dataset("person/nameless-v0", driven[:1], observation_space=BOX8, action_space=BOX3)
    demos = load_demo_source("minari:person/nameless-v0", "cargoal")
    assert demos.goal is None and demos.origin["env"] == "None"


# -- hostile and broken recordings ----------------------------------------------------------------------------
def _spoiled(episode: dict, field: str, step: int, value) -> dict:
    out = {k: v.copy() for k, v in episode.items()}
    out[field][step] = value
    return out


@pytest.mark.exact
def test_hostile_minari_datasets_are_one_line_naming_the_dataset_the_episode_and_the_field(datasets, driven):
    other = minari_dataset("hostile/other-env-v0", driven[:1], env="Pendulum-v1", observation_space=BOX8,
                           action_space=BOX3)
    assert other.env_spec.id == "Pendulum-v1"
    nan = _spoiled(driven[1], "observations", 5, np.full(8, np.nan))
    minari_dataset("hostile/nan-v0", [driven[0], nan], env=gym.make(ENV_ID, goal=PERSON_GOAL))
    wide = _spoiled(driven[0], "actions", 3, np.array([1.5, 0.2, 0.0], np.float32))
    minari_dataset("hostile/box-v0", [wide], env=gym.make(ENV_ID, goal=PERSON_GOAL))
    small = {**driven[0], "observations": driven[0]["observations"][:, :4]}
    minari_dataset("hostile/shape-v0", [small], observation_space=gym.spaces.Box(-np.inf, np.inf, (4,)),
                   action_space=BOX3)
    cases = {
        "hostile/other-env-v0": ["recorded on env 'Pendulum-v1'", "geoadapt/CarGoal-v0"],
        "hostile/nan-v0": ["episode 1", "field 'observations'", "non-finite value at step 5", "main_data.hdf5"],
        "hostile/box-v0": ["episode 0", "field 'actions' at step 3", "outside task cargoal's action box",
                           "clip_actions"],
        "hostile/shape-v0": ["field 'observation_space'", "expected a Box of shape (8,)"],
        "nobody/missing-v0": ["no local Minari dataset at", str(datasets)],
    }
    for dataset_id, parts in cases.items():
        with pytest.raises(DemoSourceError) as info:
            load_demo_source(f"minari:{dataset_id}", "cargoal")
        message = str(info.value)
        assert message.startswith(f"minari:{dataset_id}") and "\n" not in message, message
        for part in parts:
            assert part in message, (part, message)


@pytest.mark.exact
def test_clipping_is_asked_for_and_recorded(datasets, driven):
    wide = _spoiled(driven[0], "actions", 3, np.array([1.5, 0.2, 0.0], np.float32))
    wide["actions"][7] = [-2.0, 1.4, 0.0]
    minari_dataset("hostile/clip-v0", [wide, driven[1]], env=gym.make(ENV_ID, goal=PERSON_GOAL))
    demos = load_demo_source("minari:hostile/clip-v0", "cargoal", clip_actions=True)
    assert demos.origin["clip_actions"] == "True" and demos.origin["clipped_actions"] == "2"
    np.testing.assert_array_equal(demos.actions[3], np.float32([1.0, 0.2, 0.0]))
    np.testing.assert_array_equal(demos.actions[7], np.float32([-1.0, 1.0, 0.0]))
    np.testing.assert_array_equal(np.delete(demos.actions, [3, 7], axis=0),
                                  np.delete(np.concatenate([wide["actions"], driven[1]["actions"]]), [3, 7], axis=0))
    second = load_demo_source("minari:hostile/clip-v0", "cargoal", clip_actions=True, timesteps=5)
    assert second.origin["clipped_actions"] == "1"  # only the rows the trial takes are counted


@pytest.mark.exact
def test_corrupt_and_hollow_minari_files_are_one_line(datasets, driven):
    minari_dataset("broken/cut-v0", driven, env=gym.make(ENV_ID, goal=PERSON_GOAL))
    data = datasets / "broken" / "cut-v0" / "data"
    main = data / "main_data.hdf5"
    main.write_bytes(main.read_bytes()[: main.stat().st_size // 3])
    with pytest.raises(DemoSourceError, match=r"^minari:broken/cut-v0.*(not a readable Minari|cannot be read)"):
        load_demo_source("minari:broken/cut-v0", "cargoal")
    minari_dataset("broken/spaces-v0", driven[:1], env=gym.make(ENV_ID, goal=PERSON_GOAL))
    meta = datasets / "broken" / "spaces-v0" / "data" / "metadata.json"
    doc = json.loads(meta.read_text())
    del doc["observation_space"]  # Minari would make the env its spec names to find the space: refused first
    meta.write_text(json.dumps(doc))
    with pytest.raises(DemoSourceError, match="records no observation_space .*does not make a dataset's env"):
        load_demo_source("minari:broken/spaces-v0", "cargoal")
    meta.write_text("{not json")
    with pytest.raises(DemoSourceError, match=r"not a readable Minari dataset \(metadata.json"):
        load_demo_source("minari:broken/spaces-v0", "cargoal")
    with pytest.raises(DemoSourceError, match="not a Minari dataset id"):
        load_demo_source("minari:../../etc", "cargoal")


@pytest.mark.exact
def test_broken_npz_recordings_and_paths_are_one_line(tmp_path):
    demos = generate_demos(PERSON_GOAL, 80, 0)
    path = save_demos(demos, tmp_path / "d.npz")
    cut = tmp_path / "cut.npz"
    cut.write_bytes(path.read_bytes()[:200])
    arm = get_task("sawyer_reach", require=False)
    n = 10
    save_demos(type(demos)(obs=np.zeros((n, arm.obs_dim), np.float32), actions=np.zeros((n, arm.act_dim), np.float32),
                           next_obs=np.zeros((n, arm.obs_dim), np.float32), rewards=np.zeros(n, np.float32),
                           terminated=np.zeros(n, bool), truncated=np.zeros(n, bool), episode=np.zeros(n, np.int64),
                           goal=None, seed=0, frame_skip=0, task="sawyer_reach"), tmp_path / "arm.npz")
    empty = tmp_path / "empty"
    empty.mkdir()
    cases = {str(cut): "not a readable npz demo file", str(tmp_path / "arm.npz"): "recorded on task sawyer_reach",
             str(tmp_path / "missing.npz"): "no such file or directory", str(empty): "not a demo source",
             f"npz:{empty}": "a directory with no .npz demo files"}
    for source, part in cases.items():
        with pytest.raises(DemoSourceError) as info:
            load_demo_source(source, "cargoal")
        assert part in str(info.value) and "\n" not in str(info.value), str(info.value)
    with pytest.raises(DemoSourceError, match=r"field 'actions' has dtype int64, expected floating point"):
        float_rows(np.zeros((4, 3), np.int64), "x.npz: episode 0", "actions", 3)
    with pytest.raises(DemoSourceError, match=r"field 'obs' has shape \(4, 7\), expected \(T, 8\)"):
        float_rows(np.zeros((4, 7)), "x.npz: episode 0", "obs", 8)


@pytest.mark.smoke
def test_hostile_recordings_through_adapt_are_one_line_and_exit_2(datasets, driven, tmp_path, cli_in_process):
    nan = _spoiled(driven[0], "actions", 2, np.array([np.nan, 0.0, 0.0], np.float32))
    minari_dataset("cli/nan-v0", [nan], env=gym.make(ENV_ID, goal=PERSON_GOAL))
    wide = _spoiled(driven[0], "actions", 3, np.array([1.5, 0.2, 0.0], np.float32))
    minari_dataset("cli/box-v0", [wide], env=gym.make(ENV_ID, goal=PERSON_GOAL))
    minari_dataset("cli/other-v0", driven[:1], env="Pendulum-v1", observation_space=BOX8, action_space=BOX3)
    minari_dataset("cli/one-v0", driven[:1], env=gym.make(ENV_ID, goal=PERSON_GOAL))
    minari_dataset("cli/nogoal-v0", driven[:1], observation_space=BOX8, action_space=BOX3)
    for args, parts in [
        (["--demos", "minari:cli/nan-v0", "--demo-episodes", "1"], ["episode 0", "'actions'", "step 2"]),
        (["--demos", "minari:cli/nan-v0"], ["episode 0", "'actions'", "non-finite"]),  # no size: read by the CLI
        (["--demos", "minari:cli/box-v0", "--demo-episodes", "1"], ["'actions' at step 3", "action box"]),
        (["--demos", "minari:cli/other-v0"], ["recorded on env 'Pendulum-v1'"]),
        (["--demos", "minari:cli/missing-v0", "--demo-episodes", "1"], ["no local Minari dataset"]),
        (["--demos", str(tmp_path / "none.npz"), "--demo-episodes", "1"], ["none.npz: no such file"]),
        (["--demos", "minari:cli/one-v0", "--demo-episodes", "2"], ["holds", "demo_episodes asks for 2"]),
        (["--demos", "minari:cli/box-v0", "--demo-episodes", "1", "--demo-noise", "0.1"], ["demo_noise"]),
        (["--demos", "minari:", "--demo-episodes", "1"], ["minari:: names no"]),
        (["--clip-actions"], ["clip_actions applies to a recording"]),
    ]:
        _one_line_exit_2(cli_in_process([*ADAPT, *args]), *parts)
    online = ["adapt", "--target-class", "obs_align", "--optimiser", "awr", "--demos", "minari:cli/nogoal-v0"]
    _one_line_exit_2(cli_in_process(online), "optimiser awr trains in the env at the goal", "give goal")
    proc = subprocess.run([sys.executable, "-m", "geoadapt.cli", *ADAPT, "--demos", "minari:cli/nan-v0"],
                          capture_output=True, text=True, timeout=300)
    _one_line_exit_2(proc, "minari:cli/nan-v0", "episode 0", "field 'actions'")


# -- npz files and directories ---------------------------------------------------------------------------------
@pytest.mark.exact
def test_an_npz_file_and_a_directory_of_them(tmp_path):
    a = generate_demos(PERSON_GOAL, None, 1, episodes=2)
    b = generate_demos(PERSON_GOAL, None, 2, episodes=1)
    folder = tmp_path / "recs"
    folder.mkdir()
    save_demos(a, folder / "a.npz")
    save_demos(b, folder / "b.npz")
    one = load_demo_source(str(folder / "a.npz"), "cargoal")
    np.testing.assert_array_equal(one.obs, a.obs)
    assert one.goal == PERSON_GOAL and one.origin["format"] == "npz"
    both = load_demo_source(str(folder), "cargoal")
    assert both.num_episodes == 3 and len(both) == len(a) + len(b) and both.origin["files"] == "2"
    np.testing.assert_array_equal(both.actions, np.concatenate([a.actions, b.actions]))
    assert load_demo_source(f"npz:{folder}", "cargoal", episodes=2).origin["files"] == "1"  # read no further
    goalless = type(b)(**{**b.__dict__, "goal": None})
    save_demos(goalless, folder / "c.npz")
    assert load_demos(folder / "c.npz").goal is None  # the goal array is optional
    assert load_demo_source(str(folder), "cargoal").goal is None  # files that do not agree on one: none


@pytest.mark.exact
def test_a_spec_relative_source_is_made_absolute(tmp_path):
    assert resolve_source("recs/a.npz", tmp_path) == str(tmp_path / "recs/a.npz")
    assert resolve_source("npz:recs", tmp_path) == f"npz:{tmp_path / 'recs'}"
    assert resolve_source("/abs/a.npz", tmp_path) == "/abs/a.npz"
    assert resolve_source("minari:cargoal/person-v0", tmp_path) == "minari:cargoal/person-v0"  # an id, not a path


# -- LeRobot v3: state and action columns -------------------------------------------------------------------
def _lerobot(root: Path, episodes: list[dict], version: str = "v3.0") -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    (root / "meta").mkdir(parents=True)
    (root / "data" / "chunk-000").mkdir(parents=True)
    features = {"observation.state": {"dtype": "float32", "shape": [8]}, "action": {"dtype": "float32", "shape": [3]},
                "episode_index": {"dtype": "int64", "shape": [1]}, "frame_index": {"dtype": "int64", "shape": [1]},
                "next.success": {"dtype": "bool", "shape": [1]}}
    (root / "meta" / "info.json").write_text(json.dumps({"codebase_version": version, "fps": 12, "features": features,
                                                         "total_episodes": len(episodes)}))
    rows: dict[str, list] = {k: [] for k in ("observation.state", "action", "episode_index", "frame_index",
                                             "next.success")}
    for e, ep in enumerate(episodes):
        t = len(ep["actions"])
        rows["observation.state"] += ep["observations"][:-1].astype(np.float32).tolist()
        rows["action"] += ep["actions"].tolist()
        rows["episode_index"] += [e] * t
        rows["frame_index"] += list(range(t))
        rows["next.success"] += [False] * (t - 1) + [bool(ep["terminations"][-1])]
    table = pa.table({k: pa.array(v, type=pa.list_(pa.float32())) if k in ("observation.state", "action") else v
                      for k, v in rows.items()})
    pq.write_table(table, root / "data" / "chunk-000" / "file-000.parquet")
    return root


@pytest.mark.exact
def test_a_lerobot_v3_directory_reads_its_state_and_action_columns(tmp_path, driven):
    root = _lerobot(tmp_path / "lerobot", driven[:2])
    demos = load_demo_source(str(root), "cargoal")
    t = len(driven[0]["actions"])
    assert demos.num_episodes == 2 and demos.goal is None and demos.origin["format"] == "lerobot"
    np.testing.assert_array_equal(demos.obs[:t], driven[0]["observations"][:-1].astype(np.float32))
    np.testing.assert_array_equal(demos.next_obs[: t - 1], demos.obs[1:t])  # the next frame's state
    np.testing.assert_array_equal(demos.actions[:t], driven[0]["actions"])
    assert demos.terminated[t - 1] and not demos.terminated[: t - 1].any()
    old = _lerobot(tmp_path / "old", driven[:1], version="v2.1")
    with pytest.raises(DemoSourceError, match="codebase_version v2.1; geoadapt reads v3"):
        load_demo_source(f"lerobot:{old}", "cargoal")
    parquet = root / "data" / "chunk-000" / "file-000.parquet"
    parquet.write_bytes(parquet.read_bytes()[:100])
    with pytest.raises(DemoSourceError, match="file-000.parquet: not a readable parquet file"):
        load_demo_source(str(root), "cargoal")


# -- geoadapt demos --format minari --------------------------------------------------------------------------
@pytest.mark.smoke
def test_demos_writes_a_minari_dataset_that_minari_reads(datasets, cli_in_process):
    import minari

    proc = cli_in_process(["demos", "--goal", "-15,20", "--timesteps", "150", "--seed", "3", "--format", "minari",
                           "--out", "cargoal/expert-v0"])
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["out"] == "minari:cargoal/expert-v0"
    dataset = minari.load_dataset("cargoal/expert-v0")  # Minari's own API
    expert = generate_demos(PERSON_GOAL, 150, 3)
    assert dataset.total_steps == 150 and dataset.total_episodes == expert.num_episodes
    assert dataset.env_spec.id == ENV_ID and tuple(dataset.env_spec.kwargs["goal"]) == PERSON_GOAL
    first = next(dataset.iterate_episodes())
    rows = expert.episode == 0
    np.testing.assert_array_equal(first.actions, expert.actions[rows])
    np.testing.assert_array_equal(first.observations[:-1], expert.obs[rows])
    back = load_demo_source("minari:cargoal/expert-v0", "cargoal")
    for key in ("obs", "next_obs", "actions", "rewards", "terminated", "truncated", "episode"):
        np.testing.assert_array_equal(getattr(back, key), getattr(expert, key), err_msg=key)
    again = cli_in_process(["demos", "--goal", "-15,20", "--timesteps", "10", "--format", "minari", "--out",
                            "cargoal/expert-v0"])
    _one_line_exit_2(again, "--out", "exists")
    assert sorted(p.name for p in datasets.iterdir()) == ["cargoal"]  # no temporary root left behind


# -- trials --------------------------------------------------------------------------------------------------
@pytest.mark.smoke
def test_a_recording_without_a_goal_fits_saves_and_reports_no_success(datasets, driven, tmp_path, cli_in_process):
    minari_dataset("person/nogoal-v0", driven[:1], observation_space=BOX8, action_space=BOX3)
    out = tmp_path / "art"
    proc = cli_in_process([*ADAPT, "--demos", "minari:person/nogoal-v0", "--iterations", "3", "--artifacts",
                           str(out), "--json"])
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert not [k for k in doc if k.startswith("eval/")]
    assert doc["evaluation"].startswith("none: no goal given and the recording names none")
    assert doc["goal_from"] is None and doc["demo_source"] == "minari:person/nogoal-v0"
    assert doc["data/demo_timesteps"] == len(driven[0]["actions"]) and doc["config"]["goal"] == []
    assert doc["member_evidence"]  # state selection from the recording's states
    assert {"adapter.npz", "config.json", "dataset.json", "model.json"} <= {p.name for p in out.iterdir()}
    assert not (out / "trajectory.json").exists()
    import geoadapt

    assert geoadapt.load_adapter(out).act([[0.0] * 8]).shape == (1, 3)  # saved, and loads back
    _one_line_exit_2(cli_in_process(["rollout", "--artifacts", str(out)]), "names no goal", "--goal")
    scored = cli_in_process(["rollout", "--artifacts", str(out), "--goal=-15,20", "--episodes", "2", "--json"])
    assert scored.returncode == 0 and json.loads(scored.stdout)["eval/episodes"] == 2, scored.stderr


@pytest.mark.smoke
def test_a_recording_is_scored_at_the_goal_given_else_the_one_it_names(datasets, driven, cli_in_process):
    minari_dataset("person/goal-v0", driven[:1], env=gym.make(ENV_ID, goal=PERSON_GOAL))
    base = [*ADAPT, "--demos", "minari:person/goal-v0", "--iterations", "3", "--eval-episodes", "3", "--json"]
    own = json.loads(cli_in_process(base).stdout)
    assert own["goal_from"] == "recording" and own["goal"] == list(PERSON_GOAL) and own["eval/episodes"] == 3
    given = json.loads(cli_in_process([*base, "--goal", "20,20"]).stdout)
    assert given["goal_from"] == "given" and given["goal"] == [20.0, 20.0]
    assert given["demo_noise"] == 0.0 and given["config"]["demo_noise"] is None  # no expert, no DART noise
    # the same recording, the same fit: only where it is scored differs
    assert given["train/loss"] == own["train/loss"] and given["chosen_base"] == own["chosen_base"]


@pytest.mark.smoke
def test_the_recording_is_the_runs_dataset_input(datasets, driven, tmp_path, new_mlflow_store):
    from mlflow.tracking import MlflowClient

    from geoadapt.sweep.tracking.mlflow_runs import SweepTracker
    from geoadapt.trial import TrialConfig, run_trial

    minari_dataset("person/mlflow-v0", driven, env=gym.make(ENV_ID, goal=PERSON_GOAL))
    trial = tmp_path / "trial"
    config = TrialConfig(target_class="obs_align", optimiser="cem", demo_source="minari:person/mlflow-v0",
                         demo_episodes=2, iterations=2, eval_episodes=2)
    run_trial(config, artifacts_dir=trial)
    uri = new_mlflow_store(tmp_path / "mlflow.db")
    tracker = SweepTracker(tmp_path / "sweep", uri, "recorded")
    tracker.start_sweep("recorded", "name: recorded\n", "0" * 8, {})
    doc = json.loads((trial / "config.json").read_text())
    tracker.start_trial("t0", "obs_align-cem", doc["config"])
    tracker.end_trial("t0", "FINISHED", doc["metrics"], artifacts_dir=trial)
    tracker.end_sweep("FINISHED")
    assert tracker.pump(force=True)
    run = MlflowClient(uri).get_run(tracker.trial("t0")["run_id"])
    (demo_input,) = run.inputs.dataset_inputs
    dataset = demo_input.dataset
    demos = load_demo_source("minari:person/mlflow-v0", "cargoal", episodes=2)
    described = json.loads((trial / "dataset.json").read_text())
    assert dataset.name == "minari:person/mlflow-v0" and dataset.digest == described["digest"]
    tags = json.loads(dataset.source)["tags"]
    assert tags["source"] == "minari:person/mlflow-v0" and tags["format"] == "minari" and tags["episodes"] == "2"
    assert tags["location"] == str(datasets / "person" / "mlflow-v0") and tags["clipped_actions"] == "0"
    assert json.loads(dataset.profile)["features_shape"] == [len(demos), 8]


@pytest.mark.smoke
def test_a_sweep_spec_names_a_recording_beside_it_and_sweeps_its_size(tmp_path):
    from geoadapt.sweep.spec import load_spec
    from geoadapt.trial import run_trial

    folder = tmp_path / "study"
    (folder / "recs").mkdir(parents=True)
    save_demos(generate_demos(PERSON_GOAL, None, 5, episodes=3), folder / "recs" / "person.npz")
    spec = folder / "recorded.yaml"
    spec.write_text("name: recorded\ntargets: [[-15, 20]]\n"
                    "fixed: {target_class: obs_align, optimiser: cem, demo_source: recs/person.npz, iterations: 2, "
                    "eval_episodes: 2}\nspace:\n  demo_episodes: {grid: [1, 3]}\n")
    loaded = load_spec(spec)
    assert loaded.spec.fixed["demo_source"] == str(folder / "recs" / "person.npz")
    entries = loaded.plan.trials
    assert [e.config["demo_episodes"] for e in entries] == [1, 3]
    assert {e.params["demo_source"] for e in entries} == {str(folder / "recs" / "person.npz")}
    sizes = [run_trial(e.config).metrics for e in entries]
    assert [m["data/demo_episodes"] for m in sizes] == [1.0, 3.0]
    assert sizes[0]["data/demo_timesteps"] < sizes[1]["data/demo_timesteps"]
    spec.write_text(spec.read_text().replace("[1, 3]", "[1, 4]"))
    with pytest.raises(DemoSourceError, match="holds .* in 3 episode.*demo_episodes asks for 4"):
        run_trial(load_spec(spec).plan.trials[1].config)


@pytest.mark.integration
def test_a_real_sweep_over_one_recordings_size_logs_it_as_each_runs_dataset(tmp_path, ray_local, new_mlflow_store):
    from mlflow.tracking import MlflowClient

    from geoadapt.sweep.run.runner import run_sweep
    from geoadapt.sweep.spec import load_spec

    save_demos(generate_demos(PERSON_GOAL, None, 5, episodes=2), tmp_path / "person.npz")
    spec = tmp_path / "recorded.yaml"
    spec.write_text("name: recorded\ntargets: [[-15, 20]]\n"
                    "fixed: {target_class: obs_align, optimiser: cem, demo_source: person.npz, iterations: 2, "
                    "eval_episodes: 4}\nspace:\n  demo_episodes: {grid: [1, 2]}\n")
    uri = new_mlflow_store(tmp_path / "mlflow.db")
    outcome = run_sweep(load_spec(spec), tracking_uri=uri, storage=tmp_path / "runs", progress=False)
    assert outcome.finished == 2 and outcome.failed == 0
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("recorded")
    children = client.search_runs([exp.experiment_id], "tags.`geoadapt.role` = 'trial'")
    assert sorted(c.data.params["demo_episodes"] for c in children) == ["1", "2"]
    digests = set()
    for child in children:
        (demo_input,) = child.inputs.dataset_inputs
        tags = json.loads(demo_input.dataset.source)["tags"]
        assert demo_input.dataset.name == "person.npz" and tags["source"] == str(tmp_path / "person.npz")
        assert tags["episodes"] == child.data.params["demo_episodes"]
        assert child.data.params["demo_source"] == str(tmp_path / "person.npz")
        digests.add(demo_input.dataset.digest)
    assert len(digests) == 2  # the first one and the first two episodes: two datasets of one recording
