"""``geoadapt store import`` on policies trained by Stable-Baselines3 here (PPO with VecNormalize, PPO and A2C
without) and TorchScript modules written here: the conversion gives SB3's own actions (<= 1e-5 on 1,000
observations) and success rates (within 0.05 of SB3's deterministic ``predict`` on the same goal and episode seeds),
the manifest records what was read, and every class x optimiser pair runs on an imported store."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch
from adapt_fixtures import one_thread  # noqa: F401 (autouse fixture)
from store_import_fixtures import (
    EVAL_ENV,
    GOAL,
    TASK,
    FeaturePolicy,
    MeansOnly,
    save_obs_norm,
    sb3_env,
    script,
    write_spec,
)
from test_trial import PAIRS, fast_eval, tiny

from geoadapt.adapters import ADAPTERS, BaseMismatchError, build_adapter
from geoadapt.cache import file_sha256
from geoadapt.policies.importing import import_store
from geoadapt.policies.store import load_store
from geoadapt.trial import run_trial

pytestmark = pytest.mark.smoke
sb3 = pytest.importorskip("stable_baselines3")
EPISODES = 40
ENV_FLAGS = [arg for k, v in EVAL_ENV.items() for arg in ("--env", f"{k}={v}")]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Three SB3 models trained for a few thousand steps on the task's single env, saved with ``model.save``; the
    normalised one's statistics as the documented npz and as VecNormalize's own pickle."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    d = tmp_path_factory.mktemp("sb3")
    venv = VecNormalize(DummyVecEnv([sb3_env]), gamma=0.99)
    ppo_norm = sb3.PPO("MlpPolicy", venv, n_steps=256, batch_size=64, n_epochs=4, seed=1, device="cpu")
    ppo_norm.learn(2048)
    ppo_norm.save(d / "ppo_norm.zip")
    save_obs_norm(venv, d / "ppo_norm.npz")
    venv.save(str(d / "vecnormalize.pkl"))
    ppo = sb3.PPO("MlpPolicy", sb3_env(), n_steps=256, batch_size=64, n_epochs=4, seed=2, device="cpu")
    ppo.learn(1024)
    ppo.save(d / "ppo.zip")
    a2c = sb3.A2C("MlpPolicy", sb3_env(), seed=3, device="cpu",
                  policy_kwargs={"activation_fn": torch.nn.ReLU, "net_arch": [32, 16]})
    a2c.learn(1024)
    a2c.save(d / "a2c.zip")
    script(FeaturePolicy(), d / "features.pt")
    script(MeansOnly(), d / "means.pt")
    venv.training = False
    return {"dir": d, "models": {"ppo_norm": ppo_norm, "ppo": ppo, "a2c": a2c}, "venv": venv}


@pytest.fixture(scope="module")
def store(trained, tmp_path_factory):
    """One store of the three SB3 policies and the TorchScript module with features, imported by the CLI's code."""
    d = trained["dir"]
    spec = write_spec(d / "spec.yaml", [
        {"name": "ppo_norm", "goal": list(GOAL), "sb3": "ppo_norm.zip", "obs_norm": "ppo_norm.npz"},
        {"name": "ppo", "goal": list(GOAL), "sb3": "ppo.zip"},
        {"name": "a2c", "goal": list(GOAL), "sb3": "a2c.zip"},
        {"name": "script", "goal": [0, 6], "torchscript": "features.pt"},
    ], episodes=EPISODES)
    out = tmp_path_factory.mktemp("imported") / "store"
    summary = import_store(spec, out)
    return {"path": out, "summary": summary}


def observations(n: int = 1000) -> np.ndarray:
    """``n`` observations the policies meet: episodes of the env under seeded random actions."""
    env, rng, rows = sb3_env(), np.random.default_rng(0), []
    obs, _ = env.reset(seed=0)
    while len(rows) < n:
        rows.append(obs)
        low, high = (np.array(b, dtype=np.float32) for b in TASK.action_bounds)
        obs, _, terminated, truncated, _ = env.step(rng.uniform(low, high).astype(np.float32))
        if terminated or truncated:
            obs, _ = env.reset(seed=len(rows))
    return np.asarray(rows, dtype=np.float32)


def sb3_inputs(trained, name: str, obs: np.ndarray) -> np.ndarray:
    return trained["venv"].normalize_obs(obs) if name == "ppo_norm" else obs


@pytest.mark.parametrize("name", ["ppo_norm", "ppo", "a2c"])
def test_actions_are_sb3s_own(trained, store, name):
    model = trained["models"][name]
    base = {b.name: b for b in load_store(store["path"])}[name].policy
    obs = observations()
    inputs = sb3_inputs(trained, name, obs)
    with torch.no_grad():
        ours = base(torch.as_tensor(obs))
        means = model.policy.get_distribution(torch.as_tensor(inputs)).distribution.mean
    assert (ours - means).abs().max().item() <= 1e-5
    low, high = (torch.tensor(b) for b in TASK.action_bounds)
    executed = torch.minimum(torch.maximum(ours, low), high).numpy()
    predicted, _ = model.predict(inputs, deterministic=True)
    assert np.abs(executed - predicted).max() <= 1e-5
    assert torch.equal(base.log_std, model.policy.log_std.detach())


def sb3_success(trained, name: str, episodes: int) -> float:
    """SB3's own deterministic ``predict`` on the goal, one single env reset with seed 10000 + i per episode."""
    model, env, wins = trained["models"][name], sb3_env(), []
    for i in range(episodes):
        obs, _ = env.reset(seed=10_000 + i)
        done, info = False, {}
        while not done:
            action, _ = model.predict(sb3_inputs(trained, name, obs[None])[0], deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        wins.append(bool(info.get("is_success")))
    return float(np.mean(wins))


def test_evaluate_on_the_imported_store_succeeds_as_sb3_predict_does(trained, store, cli_in_process):
    r = cli_in_process(["evaluate", "--base-policies", str(store["path"]), "--episodes", str(EPISODES), *ENV_FLAGS,
                        "--json"])
    assert r.returncode == 0, r.stderr
    rows = {row["name"]: row for row in json.loads(r.stdout)["policies"]}
    manifest = {p["name"]: p for p in json.loads((store["path"] / "manifest.json").read_text())["policies"]}
    for name in ("ppo_norm", "ppo", "a2c"):
        ours = rows[name]["eval/success_rate"]
        assert abs(ours - sb3_success(trained, name, EPISODES)) <= 0.05, name
        assert manifest[name]["success_rate"] == ours  # measured at import on the same episodes
        assert manifest[name]["eval_episodes"] == EPISODES


def test_the_manifest_records_what_was_read(trained, store):
    d = trained["dir"]
    manifest = {p["name"]: p for p in json.loads((store["path"] / "manifest.json").read_text())["policies"]}
    norm = manifest["ppo_norm"]["source"]
    assert (norm["kind"], norm["file"], norm["sha256"]) == ("sb3", "ppo_norm.zip", file_sha256(d / "ppo_norm.zip"))
    assert (norm["algorithm"], norm["net_arch"], norm["activation"], norm["activation_from"]) == ("PPO", [64, 64],
                                                                                                 "tanh", "default")
    assert norm["normalisation"]["sha256"] == file_sha256(d / "ppo_norm.npz")
    assert norm["normalisation"]["clip"] == 10.0 and norm["normalisation"]["epsilon"] == 1e-8
    a2c = manifest["a2c"]["source"]
    assert (a2c["algorithm"], a2c["net_arch"], a2c["activation"], a2c["activation_from"]) == ("A2C", [32, 16], "relu",
                                                                                             "zip")
    assert a2c["normalisation"] is None and manifest["a2c"]["policy"]["normalise"] is False
    assert manifest["a2c"]["env_steps"] == trained["models"]["a2c"].num_timesteps
    script_entry = manifest["script"]
    assert script_entry["policy"]["kind"] == "torchscript" and script_entry["source"]["features"] is True
    assert script_entry["sha256"] == file_sha256(d / "features.pt")  # the module file itself, kept whole
    for entry in manifest.values():
        assert entry["import_wall_s"] > 0 and entry["eval_seed"] == 10_000


def test_a_vecnormalize_pickle_with_the_flag_reads_as_its_npz(trained, store, tmp_path):
    d = trained["dir"]
    spec = write_spec(d / "pkl.yaml", [{"name": "ppo_norm", "goal": list(GOAL), "sb3": "ppo_norm.zip",
                                        "obs_norm": "vecnormalize.pkl"}], episodes=2)
    import_store(spec, tmp_path / "pkl", unpickle=True)
    from_pkl = load_store(tmp_path / "pkl")[0].policy.state_dict()
    from_npz = {b.name: b for b in load_store(store["path"])}["ppo_norm"].policy.state_dict()
    assert from_pkl.keys() == from_npz.keys()
    assert all(torch.equal(from_pkl[k], from_npz[k]) for k in from_npz if k != "obs_norm.count")
    # the pickle carries the sample count too (the npz of the three lines does not; no action depends on it)
    assert from_pkl["obs_norm.count"].item() == pytest.approx(trained["venv"].obs_rms.count, rel=1e-6)


def test_a_torchscript_module_serves_as_a_base_with_its_features(trained, store):
    base = {b.name: b for b in load_store(store["path"])}["script"].policy
    module = FeaturePolicy()
    obs = torch.as_tensor(observations(200))
    with torch.no_grad():
        assert torch.allclose(base(obs), module(obs), atol=1e-6)
        assert torch.allclose(base.features(obs), module.features(obs), atol=1e-6)
        assert torch.allclose(base.mean_head.weight, module.out.weight, atol=1e-6)
        assert torch.allclose(base.mean_head.bias, module.out.bias, atol=1e-6)
    assert torch.allclose(base.log_std, torch.full((3,), -0.7))
    assert base.features_missing is None and not any(p.requires_grad for p in base.parameters())
    realign = build_adapter("action_realign", [base], 0, task=TASK)  # T(h) starts from the module's own head
    assert (realign.act(obs) - base(obs)).abs().max() <= 1e-5
    copy = pickle.loads(pickle.dumps(base))  # as Ray and worker processes receive it
    assert torch.equal(copy(obs), base(obs)) and not any(p.requires_grad for p in copy.parameters())


@pytest.fixture(scope="module")
def pair_store(trained, tmp_path_factory):
    """Two imported bases, one of each kind: SB3 with VecNormalize, TorchScript with features."""
    spec = write_spec(trained["dir"] / "pairs.yaml", [
        {"name": "base0", "goal": list(GOAL), "sb3": "ppo_norm.zip", "obs_norm": "ppo_norm.npz"},
        {"name": "base1", "goal": [0, 6], "torchscript": "features.pt"},
    ], episodes=2)
    return load_store(import_store(spec, tmp_path_factory.mktemp("pairs") / "store")["out"])


@pytest.mark.parametrize("target_class,optimiser", PAIRS)
def test_every_pair_runs_on_an_imported_store(target_class, optimiser, pair_store):
    result = run_trial(tiny(target_class, optimiser), bases=pair_store, evaluator=fast_eval)
    m = result.metrics
    assert 0.0 <= m["eval/success_rate"] <= 1.0 and np.isfinite(m["train/loss"])
    assert result.adapter_state


def test_a_module_without_features_serves_every_class_but_those_that_need_them(trained, tmp_path, cli_in_process):
    spec = write_spec(tmp_path / "means.yaml", [{"name": "means", "goal": list(GOAL), "torchscript":
                                                 str(trained["dir"] / "means.pt"), "log_std": -1.0}], episodes=2)
    bases = load_store(import_store(spec, tmp_path / "store")["out"])
    assert torch.equal(bases[0].policy.log_std, torch.full((3,), -1.0))
    needing = [name for name, cls in ADAPTERS.items() if cls.needs_features]
    assert needing == ["action_realign"]
    for target_class, optimiser in [("obs_align", "sgd"), ("residual", "bc"), ("soft_switch", "sgd")]:
        assert run_trial(tiny(target_class, optimiser), bases=bases, evaluator=fast_eval).adapter_state
    with pytest.raises(BaseMismatchError, match="TorchScript module means.pt has no features"):
        run_trial(tiny("action_realign", "sgd"), bases=bases, evaluator=fast_eval)
    r = cli_in_process(["adapt", "--target-class", "action_realign", "--optimiser", "sgd", "--base-policies",
                        str(tmp_path / "store"), "--iterations", "1", "--json"])
    assert r.returncode == 2 and r.stderr.strip() == ("geoadapt adapt: error: target class action_realign needs the "
                                                      "bases' penultimate features h = pi_-1(s): TorchScript module "
                                                      "means.pt has no features(obs) and head(h) methods")
