"""``geoadapt bench kernels``: geoadapt's tanh and Adam (:mod:`geoadapt.kernels`) against torch's own, one thread.

* ``tanh``: for a 64-wide activation of each row count, the seconds of a no-grad forward and of a forward and
  backward, through torch's kernel and through :func:`geoadapt.kernels.tanh`; ``max_abs_diff`` and ``equal_share``
  compare their outputs on standard-normal inputs (scaled by 3).
* ``adam``: the seconds of one step of torch's default Adam and of :func:`geoadapt.kernels.adam` on a (64, 64) MLP's
  parameters.
* ``trials`` (``--trials KINDS``): each kind's trial of ``--spec`` (the kinds of ``geoadapt bench trial``), run in
  this process with torch's kernels and with geoadapt's, alternately ``--repeats`` times; the best wall time of each
  way and their ratio. The two ways compute the same thing up to the last bits, so their eval metrics are printed
  beside the times, to be read, not expected equal.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from contextlib import nullcontext
from typing import Any

from geoadapt.bench.timing import best_mean
from geoadapt.commands._args import positive_int

ROWS = (16, 64, 256, 4000, 20000)
WIDTH = 64


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--repeats", type=positive_int, default=3, help="timings (or trials) of each way; the best is kept")
    p.add_argument("--spec", default="sample_efficiency", metavar="SPEC",
                   help="the sweep whose trials --trials runs (default: sample_efficiency)")
    p.add_argument("--trials", default=None, metavar="KINDS",
                   help="comma-separated kinds of --spec's trials (by optimiser, as in bench trial) to run both ways")


def _tanh_rows(rows: int, repeats: int) -> dict[str, float]:
    import torch

    from geoadapt import kernels

    gen = torch.Generator().manual_seed(rows)
    x = torch.randn(rows, WIDTH, generator=gen) * 3
    leaf = x.clone().requires_grad_(True)
    calls = max(20, 200_000 // (rows * WIDTH) * 10)

    def backward(fn: Callable[[torch.Tensor], torch.Tensor]) -> Callable[[], None]:
        return lambda: fn(leaf).sum().backward()

    with torch.no_grad():
        torch_fwd = best_mean(lambda: torch.tanh(x), repeats, calls)
        own_fwd = best_mean(lambda: kernels.tanh(x), repeats, calls)
        ref, own = torch.tanh(x), kernels.tanh(x)
    return {"rows": rows, "torch_forward_us": torch_fwd * 1e6, "geoadapt_forward_us": own_fwd * 1e6,
            "torch_forward_backward_us": best_mean(backward(torch.tanh), repeats, calls) * 1e6,
            "geoadapt_forward_backward_us": best_mean(backward(kernels.tanh), repeats, calls) * 1e6,
            "max_abs_diff": float((ref - own).abs().max()), "equal_share": float((ref == own).float().mean())}


def _adam_step(repeats: int) -> dict[str, float]:
    import torch

    from geoadapt import kernels
    from geoadapt.policies.mlp import mlp

    def step_time(make: Callable[[list[torch.Tensor]], torch.optim.Optimizer]) -> float:
        net = mlp((8, WIDTH, WIDTH))
        params = list(net.parameters())
        for p in params:
            p.grad = torch.ones_like(p)
        opt = make(params)
        return best_mean(opt.step, repeats, 200)

    with kernels.torch_reference():
        torch_s = step_time(lambda ps: kernels.adam(ps, lr=1e-3))
    own_s = step_time(lambda ps: kernels.adam(ps, lr=1e-3))
    return {"torch_step_us": torch_s * 1e6, "geoadapt_step_us": own_s * 1e6}


def _trials(args: argparse.Namespace) -> dict[str, Any]:
    from geoadapt import kernels
    from geoadapt.bench.trial import profile_trial, trial_kinds

    chosen = trial_kinds(args.spec, "optimiser", args.trials, only_option="--trials")
    out: dict[str, Any] = {}
    for kind, (entry, _) in chosen.items():
        walls: dict[str, list[float]] = {"torch": [], "geoadapt": []}
        metrics: dict[str, dict[str, float]] = {}
        for _ in range(args.repeats):
            for way in ("torch", "geoadapt"):
                with kernels.torch_reference() if way == "torch" else nullcontext():
                    timed = profile_trial(entry.config, profile=False)
                walls[way].append(timed["wall_s"])
                metrics[way] = {k: v for k, v in timed["trial_metrics"].items() if k.startswith("eval/")}
        best = {way: min(times) for way, times in walls.items()}
        out[kind] = {"trial": entry.name, "torch_wall_s": best["torch"], "geoadapt_wall_s": best["geoadapt"],
                     "ratio": best["geoadapt"] / best["torch"], "eval": metrics}
    return out


def run(args: argparse.Namespace) -> dict:
    # imported here: the command line imports every bench module to build its parser, which must stay light
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        result: dict[str, Any] = {"torch": torch.__version__, "torch_threads": 1,
                                  "tanh": [_tanh_rows(rows, args.repeats) for rows in ROWS],
                                  "adam": _adam_step(args.repeats)}
        if args.trials:
            result["trials"] = _trials(args)
    finally:
        torch.set_num_threads(threads)
    return result
