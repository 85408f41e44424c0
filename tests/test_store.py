"""Base-policy store: exact save/load, validation of every file, the shipped store, and the CLI commands."""

from __future__ import annotations

import json
import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from geoadapt.cli import main
from geoadapt.errors import UsageError
from geoadapt.evaluation import PolicyActor, evaluate
from geoadapt.policies import GaussianMLPPolicy, PolicyConfig
from geoadapt.policies.store import (
    MANIFEST,
    StoreEntry,
    StoreError,
    default_store_path,
    load_store,
    save_store,
)
from geoadapt.rl.base_policies import seeded_policy
from geoadapt.tasks import BASE_GOALS, CarGoal


def _entry(name: str, goal: tuple[float, float], seed: int, config: PolicyConfig | None = None) -> StoreEntry:
    policy = seeded_policy(config, seed)
    g = torch.Generator().manual_seed(seed)
    policy.obs_norm.update(torch.randn(64, 8, generator=g) * 5 + 1)  # non-trivial buffers
    with torch.no_grad():
        policy.log_std.copy_(torch.tensor([-0.3, -0.5, -0.7]))
    return StoreEntry(name=name, goal=goal, seed=seed, policy=policy, env={"id": "geoadapt/CarGoal-v0"},
                      ppo={"total_env_steps": 1024}, env_steps=1024, success_rate=0.5, eval_episodes=10,
                      mean_return=1.25, extra={"train_wall_s": 1.0})


@pytest.fixture
def store(tmp_path: Path) -> tuple[Path, list[StoreEntry]]:
    entries = [_entry("goal_a", (30.0, 0.0), 1), _entry("goal_b", (0.0, 30.0), 2)]
    path = tmp_path / "store"
    save_store(path, entries)
    return path, entries


def _manifest(path: Path) -> dict:
    return json.loads((path / MANIFEST).read_text())


def _write_manifest(path: Path, manifest: dict) -> None:
    (path / MANIFEST).write_text(json.dumps(manifest))


@pytest.mark.exact
def test_save_load_is_exact_frozen_ordered_and_loaded_once(store) -> None:
    path, entries = store
    loaded = load_store(path)
    assert [b.name for b in loaded] == ["goal_a", "goal_b"]
    for base, entry in zip(loaded, entries, strict=True):
        assert base.goal == entry.goal
        saved, got = entry.policy.state_dict(), base.policy.state_dict()
        assert saved.keys() == got.keys() and all(torch.equal(saved[k], got[k]) for k in saved)
        assert not base.policy.training and not any(p.requires_grad for p in base.policy.parameters())
        obs = torch.randn(7, 8)
        assert torch.equal(base.policy(obs), entry.policy(obs))
        m = base.manifest
        assert m["seed"] == entry.seed and m["env_steps"] == 1024 and m["success_rate"] == 0.5
        assert m["weights"] == f"{entry.name}.pt" and len(m["sha256"]) == 64
        assert re.fullmatch(r"git:[0-9a-f]{40}(\+dirty)?|geoadapt \S+", m["code_version"]), m["code_version"]
        assert m["policy"] == entry.policy.config.to_dict() and m["train_wall_s"] == 1.0
    again = load_store(path)
    assert all(a.policy is b.policy for a, b in zip(loaded, again, strict=True))
    assert _manifest(path)["format_version"] == 1


@pytest.mark.exact
def test_save_replaces_a_store_and_refuses_a_foreign_directory(store, tmp_path: Path) -> None:
    path, _ = store
    save_store(path, [_entry("goal_c", (-30.0, 0.0), 3)])
    assert [b.name for b in load_store(path)] == ["goal_c"]
    assert sorted(p.name for p in path.iterdir()) == ["goal_c.pt", MANIFEST]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp dirs left behind
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(StoreError, match="not empty"):
        save_store(foreign, [_entry("goal_c", (-30.0, 0.0), 3)])
    assert (foreign / "notes.txt").read_text() == "keep me"


@pytest.mark.exact
def test_a_store_gets_the_umask_mode(tmp_path: Path) -> None:
    """Shared between users: 0755 for the directory and 0644 for its files under umask 022, as ``mkdir`` and
    ``open`` would make them."""
    old = os.umask(0o022)
    try:
        path = save_store(tmp_path / "shared", [_entry("goal_a", (30.0, 0.0), 1)])
    finally:
        os.umask(old)
    modes = {p.name: oct(stat.S_IMODE(p.stat().st_mode)) for p in (path, *path.iterdir())}
    assert modes == {"shared": "0o755", "goal_a.pt": "0o644", MANIFEST: "0o644"}


@pytest.mark.exact
def test_store_error_is_a_usage_error() -> None:
    assert issubclass(StoreError, UsageError)


@pytest.mark.parametrize(
    "corrupt, message",
    [
        (lambda p: (p / MANIFEST).write_text("{not json"), "corrupt manifest"),
        (lambda p: (p / MANIFEST).unlink(), "manifest is missing"),
        (lambda p: _write_manifest(p, {**_manifest(p), "format_version": 99}), "format_version"),
        (lambda p: _write_manifest(p, {**_manifest(p), "policies": []}), "non-empty"),
        (lambda p: _write_manifest(p, {**_manifest(p), "policies": [
            {k: v for k, v in _manifest(p)["policies"][0].items() if k != "goal"}]}), "lacks 'goal'"),
        (lambda p: _write_manifest(p, {**_manifest(p), "policies": [
            {**_manifest(p)["policies"][0], "weights": "../x.pt"}]}), "file name inside the store"),
    ],
)
@pytest.mark.exact
def test_loader_rejects_a_bad_manifest(store, corrupt, message: str) -> None:
    path, _ = store
    corrupt(path)
    with pytest.raises(StoreError, match=message) as info:
        load_store(path)
    assert MANIFEST in str(info.value)


@pytest.mark.exact
def test_loader_rejects_a_sha_mismatch(store) -> None:
    path, _ = store
    weights = path / "goal_b.pt"
    data = bytearray(weights.read_bytes())
    data[-20] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(StoreError, match="sha256 does not match") as info:
        load_store(path)
    assert "goal_b.pt" in str(info.value)


@pytest.mark.exact
def test_loader_rejects_a_missing_weights_file(store) -> None:
    path, _ = store
    (path / "goal_a.pt").unlink()
    with pytest.raises(StoreError, match="goal_a.pt: weights file is missing"):
        load_store(path)


def _replace_weights(path: Path, name: str, state: object) -> None:
    """Write ``state`` as ``name``.pt and fix its sha256 in the manifest, so only the content is wrong."""
    import hashlib

    torch.save(state, path / f"{name}.pt")
    manifest = _manifest(path)
    for entry in manifest["policies"]:
        if entry["name"] == name:
            entry["sha256"] = hashlib.sha256((path / f"{name}.pt").read_bytes()).hexdigest()
    _write_manifest(path, manifest)


@pytest.mark.exact
def test_loader_rejects_weights_of_the_wrong_shape(store) -> None:
    path, _ = store
    wrong = GaussianMLPPolicy(PolicyConfig.of_task(CarGoal, hidden=(32, 32))).state_dict()
    _replace_weights(path, "goal_a", wrong)
    with pytest.raises(StoreError, match="goal_a.pt: weights do not match the manifest's policy config"):
        load_store(path)


@pytest.mark.exact
def test_loader_rejects_pickled_code_and_non_finite_weights(store) -> None:
    path, _ = store
    _replace_weights(path, "goal_a", {"x": object()})
    with pytest.raises(StoreError, match="goal_a.pt: cannot read weights"):
        load_store(path)
    bad = {k: v.clone() for k, v in GaussianMLPPolicy(PolicyConfig.of_task(CarGoal)).state_dict().items()}
    bad["log_std"][0] = float("nan")
    _replace_weights(path, "goal_a", bad)
    with pytest.raises(StoreError, match="NaN"):
        load_store(path)


@pytest.mark.smoke
def test_shipped_store_loads_and_each_policy_reaches_its_goal() -> None:
    bases = load_store()
    assert [b.goal for b in bases] == list(BASE_GOALS)
    manifest = _manifest(default_store_path())
    for base, entry in zip(bases, manifest["policies"], strict=True):
        assert entry["env_steps"] <= 200_000 and entry["success_rate"] >= 0.95 and entry["eval_episodes"] == 200
        scores = evaluate(PolicyActor(base.policy), base.goal, episodes=50, seed=123)
        assert scores["eval/success_rate"] >= 0.95, base.name


@pytest.mark.smoke
def test_evaluate_prints_exactly_the_agreed_json(store, capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = store
    assert main(["evaluate", "--base-policies", str(path), "--episodes", "3", "--goal", "5,5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out) == ["policies"]
    assert [p["name"] for p in out["policies"]] == ["goal_a", "goal_b"]
    for p, base in zip(out["policies"], load_store(path), strict=True):
        assert set(p) == {"name", "goal", "eval/success_rate", "eval/mean_return"} and p["goal"] == [5.0, 5.0]
        # the numbers of the documented evaluation: the policy on the given goal, 3 episodes from seed 10000
        scores = evaluate(PolicyActor(base.policy), (5.0, 5.0), episodes=3, seed=10_000)
        assert (p["eval/success_rate"], p["eval/mean_return"]) == (scores["eval/success_rate"],
                                                                   scores["eval/mean_return"]), p["name"]


@pytest.mark.parametrize("workers", ["1", "2"])  # in-process, and parallel worker processes
@pytest.mark.smoke
def test_pretrain_writes_a_loadable_store(tmp_path: Path, capsys: pytest.CaptureFixture[str], workers: str) -> None:
    out = tmp_path / "bases"
    argv = ["pretrain", "--goals", "10,0", "0,10", "--steps", "1024", "--episodes", "4", "--out", str(out),
            "--workers", workers, "--seed", "3"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert [p["name"] for p in summary["policies"]] == ["goal_10_0", "goal_0_10"]
    bases = load_store(out)
    assert [b.goal for b in bases] == [(10.0, 0.0), (0.0, 10.0)]
    assert all(b.manifest["env_steps"] == 1024 and b.manifest["seed"] == 3 for b in bases)
    assert summary["workers"] == int(workers)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "geoadapt.cli", *args], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize(
    "args, needle",
    [
        (("pretrain", "--goals", "abc"), "--goals"),
        (("pretrain", "--steps", "0"), "--steps"),
        (("evaluate", "--episodes", "-1"), "--episodes"),
        (("evaluate", "--goal", "1,2,3"), "--goal"),
    ],
)
@pytest.mark.smoke
def test_cli_bad_arguments_exit_2_with_one_line(args: tuple[str, ...], needle: str, cli_in_process) -> None:
    proc = cli_in_process(list(args))
    assert proc.returncode == 2 and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0]


@pytest.mark.smoke
def test_cli_bad_store_and_out_dirs_exit_2_naming_the_file(store, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """In process (``geoadapt`` is ``sys.exit(main())``): an uncaught error would fail the test as it would the CLI."""
    path, _ = store
    (path / MANIFEST).write_text("[]")
    assert main(["evaluate", "--base-policies", str(path), "--json"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1 and str(path / MANIFEST) in err
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "x.txt").write_text("x")
    assert main(["pretrain", "--out", str(foreign), "--steps", "1024"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1 and "--out" in err
    assert (foreign / "x.txt").read_text() == "x" and sorted(p.name for p in foreign.iterdir()) == ["x.txt"]
