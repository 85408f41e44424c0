"""geoadapt's tanh and Adam (geoadapt.kernels): torch's results to the last bits, gradients and vmap included, state
dicts unchanged, and ``geoadapt bench kernels`` measuring the two ways."""

import json

import pytest
import torch
from torch.func import grad, vmap

from geoadapt import kernels
from geoadapt.kernels import NUMPY_TANH_MIN, Tanh, adam, tanh, torch_reference
from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig

pytestmark = pytest.mark.exact

ULP_BOUND = 1.2e-7  # tanh is in (-1, 1): one float32 ulp there is at most 6e-8


def _inputs(rows: int, dtype=torch.float32, seed: int = 0) -> torch.Tensor:
    return torch.randn(rows, 64, generator=torch.Generator().manual_seed(seed), dtype=dtype) * 3


@pytest.mark.parametrize("rows", [1, NUMPY_TANH_MIN // 64 - 1, NUMPY_TANH_MIN // 64, 2000])
def test_tanh_is_torch_tanh_to_the_last_bits(rows):
    x = _inputs(rows)
    y = tanh(x)
    assert y.dtype == x.dtype and y.shape == x.shape
    if x.numel() < NUMPY_TANH_MIN:
        assert torch.equal(y, torch.tanh(x))  # small tensors keep torch's kernel
    assert float((y - torch.tanh(x)).abs().max()) <= ULP_BOUND
    assert torch.equal(tanh(x), y)  # deterministic


def test_its_gradient_is_tanh_backward_above_and_below_the_threshold():
    for rows in (2, 200):
        x = _inputs(rows, torch.float64).requires_grad_(True)
        assert torch.autograd.gradcheck(tanh, (x,))
        tanh(x).sum().backward()
        assert torch.allclose(x.grad, 1 - torch.tanh(x.detach()) ** 2, atol=1e-12)


def test_under_vmap_the_batch_is_taken_whole_and_grad_works():
    xs = _inputs(8 * 1000).reshape(8, 1000, 64)
    with torch.no_grad():
        batched = vmap(tanh)(xs)
    assert torch.equal(batched, tanh(xs.reshape(-1, 64)).reshape(xs.shape))
    small = _inputs(6, torch.float64)[:, :5]
    grads = vmap(grad(lambda v: tanh(v).sum()))(small)
    assert torch.allclose(grads, 1 - torch.tanh(small) ** 2, atol=1e-12)


def test_torch_reference_gives_torch_s_own_kernels():
    x = _inputs(2000)
    with torch_reference():
        assert torch.equal(tanh(x), torch.tanh(x))
        opt = adam([torch.zeros(3, requires_grad=True)], lr=0.1)
        assert not opt.defaults["fused"] and not opt.defaults["foreach"]
    assert kernels._reference is False
    assert adam([torch.zeros(3, requires_grad=True)], lr=0.1).defaults["fused"]


def test_the_tanh_module_adds_no_state_and_networks_load_as_before():
    policy = GaussianMLPPolicy(PolicyConfig(obs_dim=5, act_dim=2))
    assert isinstance(policy.body[1], Tanh)
    plain = torch.nn.Sequential(torch.nn.Linear(5, 64), torch.nn.Tanh(), torch.nn.Linear(64, 64), torch.nn.Tanh())
    assert set(policy.body.state_dict()) == set(plain.state_dict())
    plain.load_state_dict(policy.body.state_dict())
    obs = _inputs(300)[:, :5]
    with torch.no_grad():
        assert float((policy.body(obs) - plain(obs)).abs().max()) <= 1e-6


def test_adam_takes_torch_s_adam_steps():
    start = _inputs(4, seed=1)
    params = {way: start.clone().requires_grad_(True) for way in ("torch", "geoadapt")}
    with torch_reference():
        reference = adam([params["torch"]], lr=0.01, weight_decay=1e-3)
    own = adam([params["geoadapt"]], lr=0.01, weight_decay=1e-3)
    for _ in range(20):
        for way, opt in (("torch", reference), ("geoadapt", own)):
            opt.zero_grad()
            (params[way] ** 2).sum().backward()
            opt.step()
    assert not torch.equal(params["torch"], start)
    assert torch.allclose(params["torch"], params["geoadapt"], atol=1e-6)


def test_bench_kernels_times_both_ways(cli_in_process, tmp_path):
    proc = cli_in_process(["bench", "kernels", "--repeats", "1", "--json"])
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    rows = [entry["rows"] for entry in result["tanh"]]
    assert rows == sorted(rows) and len(rows) >= 4
    for entry in result["tanh"]:
        assert entry["max_abs_diff"] <= ULP_BOUND and 0 < entry["torch_forward_us"] and 0 < entry["geoadapt_forward_us"]
    assert result["tanh"][0]["equal_share"] == 1.0  # below the threshold: torch's kernel itself
    assert result["adam"]["torch_step_us"] > 0 and result["adam"]["geoadapt_step_us"] > 0
    spec = tmp_path / "tiny.yaml"
    spec.write_text("name: kernels-tiny\nspace:\n  optimiser: {grid: [bc]}\n"
                    "fixed: {target_class: action_align, demo_timesteps: 40, iterations: 3, eval_episodes: 2, "
                    "selection: train}\n")
    trials = cli_in_process(["bench", "kernels", "--repeats", "1", "--spec", str(spec), "--trials", "bc", "--json"])
    assert trials.returncode == 0, trials.stderr
    bc = json.loads(trials.stdout.strip().splitlines()[-1])["trials"]["bc"]
    assert bc["torch_wall_s"] > 0 and bc["geoadapt_wall_s"] > 0
    assert bc["ratio"] == pytest.approx(bc["geoadapt_wall_s"] / bc["torch_wall_s"])
    assert set(bc["eval"]) == {"torch", "geoadapt"}
    bad = cli_in_process(["bench", "kernels", "--spec", str(spec), "--trials", "awr"])
    assert bad.returncode == 2 and "--trials: no trial of kind awr" in bad.stderr and "Traceback" not in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
