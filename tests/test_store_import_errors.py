"""``geoadapt store import`` on hostile, broken and unconvertible files and specs: one line naming the file and the
problem, exit 2, no traceback, nothing written at --out, and no payload ever run. The SB3 zips here are real
``model.save`` files, built untrained (only their layout matters); the policy config's new fields read old
manifests as before."""

from __future__ import annotations

import json
import pickle
import sys
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch
from store_import_fixtures import (
    MeansOnly,
    Payload,
    replace_member,
    sb3_env,
    script,
    torch_bytes,
    untrained_sb3,
    write_spec,
)
from torch import nn

from geoadapt.policies.mlp import GaussianMLPPolicy, NoNorm, PolicyConfig, RunningNorm
from geoadapt.policies.store import load_store

pytestmark = pytest.mark.exact
pytest.importorskip("stable_baselines3")


@pytest.fixture(scope="module")
def zips(tmp_path_factory):
    d = tmp_path_factory.mktemp("zips")
    return {"ppo": untrained_sb3(d / "ppo.zip"),
            "relu": untrained_sb3(d / "relu.zip", policy_kwargs={"activation_fn": nn.ReLU})}


def refused(cli, tmp_path, policies, needle, *flags, out=None):
    """Run an import that must fail: exit 2, one stderr line with ``needle``, no traceback, --out not written."""
    spec = write_spec(tmp_path / "spec.yaml", policies)
    out = out or tmp_path / "out"
    before = sorted(p.name for p in tmp_path.iterdir())
    r = cli(["store", "import", str(spec), "--out", str(out), *flags])
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    if out == tmp_path / "out":
        assert not out.exists()
        assert sorted(p.name for p in tmp_path.iterdir()) == before  # no temporary sibling left either
    return lines[0]


def entry(**source):
    return {"name": "p", "goal": [6, 0], **source}


# -- payloads never run -------------------------------------------------------------------------------------------
def test_a_policy_pth_carrying_a_pickle_payload_is_refused_unrun(cli_in_process, tmp_path, zips):
    marker = tmp_path.parent / f"{tmp_path.name}_marker"
    replace_member(zips["ppo"], "policy.pth", torch_bytes(Payload(marker)), tmp_path / "hostile.zip")
    line = refused(cli_in_process, tmp_path, [entry(sb3="hostile.zip")], "hostile.zip: policy.pth refused")
    assert "not plain tensors" in line
    assert not marker.exists()


def test_a_torchscript_path_holding_a_pickle_is_refused_unrun(cli_in_process, tmp_path):
    marker = tmp_path.parent / f"{tmp_path.name}_marker"
    (tmp_path / "evil.pt").write_bytes(torch_bytes(Payload(marker)))
    refused(cli_in_process, tmp_path, [entry(torchscript="evil.pt")], "evil.pt: not a TorchScript module")
    assert not marker.exists()


def test_an_npz_carrying_a_pickle_is_refused_unrun(cli_in_process, tmp_path, zips):
    marker = tmp_path.parent / f"{tmp_path.name}_marker"
    np.savez(tmp_path / "norm.npz", mean=np.array([Payload(marker)], dtype=object), var=np.ones(8), clip=10.0,
             epsilon=1e-8)
    refused(cli_in_process, tmp_path, [entry(sb3=str(zips["ppo"]), obs_norm="norm.npz")],
            "norm.npz: not a readable npz of numbers")
    assert not marker.exists()


def test_a_vecnormalize_pickle_needs_the_flag_and_even_then_builds_only_its_own_classes(cli_in_process, tmp_path,
                                                                                       zips):
    marker = tmp_path.parent / f"{tmp_path.name}_marker"
    (tmp_path / "vn.pkl").write_bytes(pickle.dumps(Payload(marker)))
    policies = [entry(sb3=str(zips["ppo"]), obs_norm="vn.pkl")]
    refused(cli_in_process, tmp_path, policies, "vn.pkl: a pickle; reading it means unpickling: give --unpickle")
    line = refused(cli_in_process, tmp_path, policies, "vn.pkl: refused", "--unpickle")
    assert "io.open, which a VecNormalize file does not" in line
    assert not marker.exists()


# -- broken files ----------------------------------------------------------------------------------------------------
def test_a_truncated_zip(cli_in_process, tmp_path, zips):
    data = zips["ppo"].read_bytes()
    # zipfile alone would open what remains as a zip inside it (policy.optimizer.pth, itself a zip)
    for name, cut in [("cut.zip", data[:-200]), ("half.zip", data[: len(data) // 2]), ("tiny.zip", data[:10])]:
        (tmp_path / name).write_bytes(cut)
        refused(cli_in_process, tmp_path, [entry(sb3=name)], f"{name}: not a readable zip (truncated or corrupt")


def test_a_zip_without_policy_weights(cli_in_process, tmp_path, zips):
    with zipfile.ZipFile(tmp_path / "nodata.zip", "w") as z:
        z.writestr("data", zipfile.ZipFile(zips["ppo"]).read("data"))
    refused(cli_in_process, tmp_path, [entry(sb3="nodata.zip")], "nodata.zip: no 'policy.pth' in the zip")
    (tmp_path / "flipped.zip").write_bytes(zips["ppo"].read_bytes().replace(b"log_std", b"log_sdt"))
    refused(cli_in_process, tmp_path, [entry(sb3="flipped.zip")], "flipped.zip: not a readable zip")


def test_nan_weights(cli_in_process, tmp_path, zips):
    import io

    state = torch.load(io.BytesIO(zipfile.ZipFile(zips["ppo"]).read("policy.pth")), weights_only=True)
    state["action_net.weight"][0, 0] = float("nan")
    replace_member(zips["ppo"], "policy.pth", torch_bytes(state), tmp_path / "nan.zip")
    refused(cli_in_process, tmp_path, [entry(sb3="nan.zip")], "nan.zip: policy.pth has NaN, infinite or non-float "
            "values (action_net.weight)")


@pytest.mark.parametrize("arrays,needle", [
    ({"mean": np.zeros(5)}, "'mean' has shape (5,), the task's observations have (8,)"),
    ({"var": np.full(8, np.nan)}, "'var' has NaN or infinite values"),
    ({"var": -np.ones(8)}, "'var' has negative values"),
    ({"clip": 0.0}, "'clip' must be > 0"),
    ({"epsilon": None}, "no 'epsilon'"),
    ({"scale": 2.0}, "unknown array 'scale'"),
])
def test_a_bad_normaliser(cli_in_process, tmp_path, zips, arrays, needle):
    values = {"mean": np.zeros(8), "var": np.ones(8), "clip": 10.0, "epsilon": 1e-8, **arrays}
    np.savez(tmp_path / "norm.npz", **{k: v for k, v in values.items() if v is not None})
    refused(cli_in_process, tmp_path, [entry(sb3=str(zips["ppo"]), obs_norm="norm.npz")], f"norm.npz: {needle}")


def test_missing_files(cli_in_process, tmp_path, zips):
    refused(cli_in_process, tmp_path, [entry(sb3="nowhere.zip")], "nowhere.zip: file does not exist")
    refused(cli_in_process, tmp_path, [entry(sb3=str(zips["ppo"]), obs_norm="gone.npz")],
            "gone.npz: file does not exist")
    refused(cli_in_process, tmp_path, [entry(torchscript="gone.pt")], "gone.pt: file does not exist")


# -- what cannot be converted exactly ---------------------------------------------------------------------------------
def test_a_policy_of_another_task_shape(cli_in_process, tmp_path):
    untrained_sb3(tmp_path / "pendulum.zip", env=gym.make("Pendulum-v1"))
    refused(cli_in_process, tmp_path, [entry(sb3="pendulum.zip")],
            "pendulum.zip: observation_space has shape [3], the task's is [8]")


def test_other_action_bounds(cli_in_process, tmp_path):
    class Symmetric(gym.Wrapper):
        action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)

    untrained_sb3(tmp_path / "sym.zip", env=Symmetric(sb3_env()))
    refused(cli_in_process, tmp_path, [entry(sb3="sym.zip")], "sym.zip: action_space bounds low [-1.0, -1.0, -1.0]")


def test_gsde_and_other_policies_are_refused(cli_in_process, tmp_path):
    untrained_sb3(tmp_path / "sde.zip", use_sde=True)
    refused(cli_in_process, tmp_path, [entry(sb3="sde.zip")], "sde.zip: trained with gSDE (use_sde)")
    untrained_sb3(tmp_path / "sac.zip", algorithm="SAC", buffer_size=100)
    refused(cli_in_process, tmp_path, [entry(sb3="sac.zip")], "sac.zip: policy class SACPolicy is not supported")


def test_the_activation_named_in_the_spec_must_not_contradict_the_zip(cli_in_process, tmp_path, zips):
    refused(cli_in_process, tmp_path, [entry(sb3=str(zips["relu"]), activation="tanh")],
            "the spec's activation tanh contradicts the zip's activation_fn <class 'torch.nn.modules.activation.ReLU'>")


def test_torchscript_modules_that_break_the_interface(cli_in_process, tmp_path):
    class NotAffine(MeansOnly):
        @torch.jit.export
        def features(self, obs: torch.Tensor) -> torch.Tensor:
            return self.net[1](self.net[0](obs))

        @torch.jit.export
        def head(self, h: torch.Tensor) -> torch.Tensor:
            return torch.tanh(self.net[2](h))

    class NoHead(MeansOnly):
        @torch.jit.export
        def features(self, obs: torch.Tensor) -> torch.Tensor:
            return self.net[1](self.net[0](obs))

    class Wide(nn.Module):
        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return obs[:, :4]

    script(NotAffine(), tmp_path / "bent.pt")
    refused(cli_in_process, tmp_path, [entry(torchscript="bent.pt")], "bent.pt: head(h) is not affine")
    script(NoHead(), tmp_path / "nohead.pt")
    refused(cli_in_process, tmp_path, [entry(torchscript="nohead.pt")], "nohead.pt: it has features() but no head()")
    script(Wide(), tmp_path / "wide.pt")
    refused(cli_in_process, tmp_path, [entry(torchscript="wide.pt")],
            "wide.pt: forward(obs) gives (64, 4) torch.float32 for a batch of 64 observations, expected (64, 3)")
    script(MeansOnly(), tmp_path / "means.pt")
    refused(cli_in_process, tmp_path, [entry(torchscript="means.pt", log_std=[0.0, 1.0])],
            "log_std: 2 numbers, the task's actions have 3")

    class Picky(MeansOnly):  # passes the probe batch, raises on the evaluation's
        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            if obs.shape[0] != 64:
                raise RuntimeError("only batches of 64")
            return self.net(obs)

    script(Picky(), tmp_path / "picky.pt")
    refused(cli_in_process, tmp_path, [entry(torchscript="picky.pt")],
            "picky.pt: failed in its evaluation (builtins.RuntimeError: only batches of 64)")


# -- specs ---------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("policy,needle", [
    ({"name": "p", "goal": [6, 0]}, "policies[0]: give exactly one source of sb3, torchscript (given: none)"),
    ({"name": "p", "goal": [6, 0], "sb3": "a.zip", "torchscript": "b.pt"}, "(given: sb3, torchscript)"),
    ({"name": "p", "goal": [6, 0], "sb3": "a.zip", "obs_nrom": "n.npz"}, "policies[0].obs_nrom: Extra inputs"),
    ({"name": "p", "goal": [6], "sb3": "a.zip"}, "policies[0].goal:"),
    ({"name": "../p", "goal": [6, 0], "sb3": "a.zip"}, "policies[0].name must be a plain file name"),
    ({"goal": [6, 0], "sb3": "a.zip"}, "policies[0] lacks 'name'"),
    ({"name": "p", "goal": [6, 0], "sb3": "a.zip", "activation": "swish"}, "policies[0].activation:"),
])
def test_a_bad_entry_names_its_field(cli_in_process, tmp_path, policy, needle):
    refused(cli_in_process, tmp_path, [policy], needle)


def test_bad_top_level_fields(cli_in_process, tmp_path):
    spec = tmp_path / "spec.yaml"
    for text, needle in [("task: cargoal\npolicies: []\n", "spec.yaml.policies:"),
                         ("task: nosuchtask\npolicies: [{name: p, goal: [1, 0], sb3: a.zip}]\n", "task:"),
                         ("task: cargoal\nepisodes: 0\npolicies: [{name: p, goal: [1, 0], sb3: a.zip}]\n",
                          "spec.yaml.episodes:"),
                         ("task: cargoal\nenv: {frictoin: 1}\npolicies: [{name: p, goal: [1, 0], sb3: a.zip}]\n",
                          "env: unknown parameter 'frictoin'"),
                         ("[1, 2", "not a readable YAML spec")]:
        spec.write_text(text)
        r = cli_in_process(["store", "import", str(spec), "--out", str(tmp_path / "out")])
        assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = cli_in_process(["store", "import", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "out")])
    assert r.returncode == 2 and "none.yaml: spec file does not exist" in r.stderr
    assert not (tmp_path / "out").exists()


def test_a_failed_import_leaves_the_store_at_out_as_it_was(cli_in_process, tmp_path, zips):
    out = tmp_path / "store"
    spec = write_spec(tmp_path / "good.yaml", [entry(sb3=str(zips["ppo"]))])
    assert cli_in_process(["store", "import", str(spec), "--out", str(out)]).returncode == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    data = zips["ppo"].read_bytes()
    (tmp_path / "cut.zip").write_bytes(data[:100])
    policies = [entry(sb3=str(zips["ppo"])), {"name": "q", "goal": [0, 6], "sb3": "cut.zip"}]
    refused(cli_in_process, tmp_path, policies, "cut.zip: not a readable zip", out=out)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".store")]


# -- the policy config's new fields ------------------------------------------------------------------------------------
def test_an_old_policy_record_reads_with_the_values_its_policies_were_built_with():
    old = {"obs_dim": 8, "act_dim": 3, "hidden": [64, 64], "log_std_init": 0.0}
    config = PolicyConfig.from_dict(old)
    assert config == PolicyConfig(obs_dim=8, act_dim=3)
    assert (config.activation, config.normalise, config.norm_eps, config.norm_clip) == ("tanh", True, 1e-8, 10.0)
    assert PolicyConfig.from_dict(config.to_dict()) == config
    policy = GaussianMLPPolicy(config)
    assert isinstance(policy.obs_norm, RunningNorm) and (policy.obs_norm.eps, policy.obs_norm.clip) == (1e-8, 10.0)
    with pytest.raises(ValueError, match="activation 'swish' is not one of"):
        PolicyConfig(obs_dim=8, act_dim=3, activation="swish")


def test_no_normaliser_is_an_exact_identity_and_a_clip_of_none_clips_nothing():
    x = torch.tensor([[-150.0, 49.0, 1e-30, -0.0, 1e6, 3.0, -7.5, 0.25]])
    policy = GaussianMLPPolicy(PolicyConfig(obs_dim=8, act_dim=3, normalise=False))
    assert isinstance(policy.obs_norm, NoNorm) and not list(policy.obs_norm.buffers())
    assert torch.equal(policy.obs_norm(x), x)
    norm = RunningNorm(8, eps=0.0, clip=None)
    assert torch.equal(norm(x), x)  # mean 0, var 1: (x - 0) / 1
    assert RunningNorm(8)(x).abs().max() == 10.0


def test_the_importer_needs_neither_sb3_nor_cloudpickle(cli_in_process, tmp_path, zips, monkeypatch):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([sb3_env]))
    venv.reset()
    venv.save(str(tmp_path / "vn.pkl"))
    for module in [m for m in sys.modules if m.split(".")[0] in ("stable_baselines3", "cloudpickle")]:
        monkeypatch.delitem(sys.modules, module)
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # any import of them now fails
    monkeypatch.setitem(sys.modules, "cloudpickle", None)
    spec = write_spec(tmp_path / "spec.yaml", [entry(sb3=str(zips["relu"]), obs_norm="vn.pkl")])
    r = cli_in_process(["store", "import", str(spec), "--out", str(tmp_path / "out"), "--unpickle", "--json"])
    assert r.returncode == 0, r.stderr
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())["policies"][0]
    assert manifest["source"]["activation"] == "relu" and manifest["source"]["normalisation"]["file"] == "vn.pkl"
    norm = load_store(tmp_path / "out")[0].policy.obs_norm
    assert torch.equal(norm.mean, torch.as_tensor(venv.obs_rms.mean, dtype=torch.float32))
