"""Expert demonstrations: exact length, whole episodes, the npz round trip, and a loader that refuses bad files."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from geoadapt.demos import DemoFileError, generate_demos, load_demos, save_demos
from geoadapt.tasks import TARGET_GOAL


@pytest.mark.exact
def test_exactly_n_timesteps_of_whole_episodes():
    demos = generate_demos(TARGET_GOAL, 500, seed=3)
    assert len(demos) == 500
    assert demos.num_episodes >= 7
    ends = np.flatnonzero(demos.dones)
    assert ends[-1] == 499 and demos.truncated[-1]  # the file's cut
    # Every episode but the last ends in success; consecutive rows chain obs within an episode.
    assert demos.terminated[ends[:-1]].all()
    same_episode = demos.episode[1:] == demos.episode[:-1]
    np.testing.assert_array_equal(demos.next_obs[:-1][same_episode], demos.obs[1:][same_episode])
    assert demos.rewards[demos.terminated].min() > 0.5


@pytest.mark.exact
def test_deterministic_for_a_seed():
    a, b = generate_demos((30.0, 0.0), 200, seed=1), generate_demos((30.0, 0.0), 200, seed=1)
    c = generate_demos((30.0, 0.0), 200, seed=2)
    np.testing.assert_array_equal(a.obs, b.obs)
    assert not np.array_equal(a.obs, c.obs)


@pytest.mark.exact
def test_round_trip(tmp_path):
    demos = generate_demos((0.0, 30.0), 150, seed=4)
    path = save_demos(demos, tmp_path / "d.npz")
    back = load_demos(path)
    for key, arr in demos.arrays().items():
        np.testing.assert_array_equal(back.arrays()[key], arr)
    assert back.goal == (0.0, 30.0) and back.seed == 4
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def _write(path, **overrides):
    arrays = generate_demos((30.0, 0.0), 50, seed=0).arrays()
    arrays.update(overrides)
    for key in [k for k, v in overrides.items() if v is None]:
        del arrays[key]
    np.savez(path, **arrays)
    return path


@pytest.mark.exact
@pytest.mark.parametrize(
    "overrides,message",
    [
        ({"obs": np.zeros((50, 7), np.float32)}, "'obs' has shape"),
        ({"actions": np.zeros((50, 3), np.float64)}, "'actions' has dtype"),
        ({"rewards": np.zeros(49, np.float32)}, "'rewards' has shape"),
        ({"episode": None}, "missing array"),
        ({"obs": np.full((50, 8), np.nan, np.float32)}, "non-finite"),
        ({"meta": np.array([99, 0, 4], np.int64)}, "format version"),
        ({"episode": np.arange(50, dtype=np.int64) * 2}, "'episode' must count"),
    ],
)
@pytest.mark.exact
def test_loader_rejects_mis_shaped_files(tmp_path, overrides, message):
    path = _write(tmp_path / "bad.npz", **overrides)
    with pytest.raises(DemoFileError, match=message) as info:
        load_demos(path)
    assert str(path) in str(info.value)


@pytest.mark.exact
def test_loader_rejects_corrupt_and_missing_files(tmp_path):
    path = save_demos(generate_demos((30.0, 0.0), 50, seed=0), tmp_path / "d.npz")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DemoFileError, match="not a readable npz"):
        load_demos(path)
    with pytest.raises(DemoFileError, match="no such demo file"):
        load_demos(tmp_path / "missing.npz")
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, obs=np.array([{"a": 1}], dtype=object))
    with pytest.raises(DemoFileError):
        load_demos(pickled)
    assert zipfile.is_zipfile(pickled)


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "geoadapt.cli", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.smoke
def test_demos_cli_writes_file(tmp_path):
    out = tmp_path / "demos.npz"
    proc = run_cli("demos", "--goal", "21.2,21.2", "--timesteps", "120", "--seed", "5", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert len(load_demos(out)) == 120


@pytest.mark.smoke
@pytest.mark.parametrize(
    "args,name",
    [
        (["--goal", "1", "--timesteps", "10"], "--goal"),
        (["--goal", "a,b", "--timesteps", "10"], "--goal"),
        (["--goal", "1,2", "--timesteps", "0"], "--timesteps"),
        (["--goal", "1,2", "--timesteps", "-3"], "--timesteps"),
    ],
)
@pytest.mark.smoke
def test_demos_cli_bad_input_is_one_line_exit_2(tmp_path, args, name):
    out = tmp_path / "x.npz"
    proc = run_cli("demos", *args, "--out", str(out))
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and name in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


@pytest.mark.smoke
def test_demos_cli_unwritable_out(tmp_path):
    out = tmp_path / "missing_dir" / "x.npz"
    proc = run_cli("demos", "--goal", "1,2", "--timesteps", "10", "--out", str(out))
    assert proc.returncode == 2 and "--out" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not out.parent.exists()


@pytest.mark.exact
def test_dart_noise_demos_are_seeded_and_label_the_expert_action():
    from geoadapt.expert import expert_action

    a = generate_demos(TARGET_GOAL, 200, seed=1, noise=0.5)
    b = generate_demos(TARGET_GOAL, 200, seed=1, noise=0.5)
    clean = generate_demos(TARGET_GOAL, 200, seed=1)
    assert np.array_equal(a.obs, b.obs) and a.noise == 0.5 and clean.noise == 0.0
    assert not np.allclose(a.obs, clean.obs)  # the noise moves the car off the expert's own path
    np.testing.assert_allclose(a.actions, expert_action(a.obs, np.asarray(TARGET_GOAL)), atol=1e-6)


@pytest.mark.exact
def test_dart_noise_round_trips_and_noise_free_keeps_its_cache_key(tmp_path):
    from geoadapt.cache import demo_recipe

    back = load_demos(save_demos(generate_demos(TARGET_GOAL, 50, seed=0, noise=0.3), tmp_path / "n.npz"))
    assert back.noise == 0.3
    assert "noise" not in demo_recipe(TARGET_GOAL, 50, 0) and demo_recipe(TARGET_GOAL, 50, 0, noise=0.3)["noise"] == 0.3


@pytest.mark.smoke
@pytest.mark.parametrize("bad", ["-0.5", "nan", "loud"])
@pytest.mark.smoke
def test_demos_cli_rejects_a_bad_noise_std(tmp_path, bad):
    out = tmp_path / "x.npz"
    proc = run_cli("demos", "--goal", "1,2", "--timesteps", "10", "--noise", bad, "--out", str(out))
    assert proc.returncode == 2 and "--noise" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.smoke
def test_demos_cli_writes_noisy_demos(tmp_path):
    out = tmp_path / "noisy.npz"
    proc = run_cli("demos", "--goal", "1,2", "--timesteps", "30", "--noise", "0.3", "--out", str(out))
    assert proc.returncode == 0 and json.loads(proc.stdout)["noise"] == 0.3
    assert load_demos(out).noise == 0.3
