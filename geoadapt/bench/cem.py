"""``geoadapt bench cem``: CEM's batched population evaluation (``functional_call`` + ``vmap``) against a
Python loop over the population: the same losses, and the time of each.

The base policy is a freshly initialised GaussianMLPPolicy (weights do not change the cost), the demos are
the expert's on the default target goal; one thread unless ``--threads`` says otherwise.

``one_pass_s`` is the loss of all population x minibatch rows with a single parameter set, in chunks of the
batched call's size (:data:`~geoadapt.losses.ROWS_PER_CHUNK` rows) and without ``vmap``: the
arithmetic a batched evaluation cannot avoid when nothing is shared between members (obs_align: every member
runs the base network on its own transformed states). ``speedup_ceiling_unshared`` = ``loop_s / one_pass_s``
is then the most any batching can gain over the loop; classes whose members share work (action_realign's
features, the switching classes' base actions) can exceed it.
"""

from __future__ import annotations

import argparse

from geoadapt.bench.timing import best_mean
from geoadapt.commands._args import positive_int
from geoadapt.errors import UsageError


def cem_classes() -> tuple[str, ...]:
    """The registered classes CEM searches, in registry order; a subclass with its parent's trainable parameters
    and loss (hard switching's W is soft switching's) evaluates the same population loss and is timed once."""
    # imported here, as in run (module docstring of geoadapt.commands.bench: the parser imports this module)
    from geoadapt.adapters import ADAPTERS
    from geoadapt.optim.cem import CEM

    fits = [c for c in ADAPTERS.values() if CEM.pair_reason(c) is None]
    return tuple(c.name for c in fits if not any(
        p is not c and issubclass(c, p) and p.default_loss() == c.default_loss() for p in fits))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--target-class", default="all", metavar="NAME",
                   help="a class CEM searches (default: all of them)")
    p.add_argument("--population", type=positive_int, default=256)
    p.add_argument("--demo-timesteps", type=positive_int, default=2000)
    p.add_argument("--minibatch", type=positive_int, default=256, help="demo rows per evaluation (CEM's default)")
    p.add_argument("--repeats", type=positive_int, default=5)
    p.add_argument("--threads", type=positive_int, default=1)
    p.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> dict:
    # imported here: the command line imports every bench module to build its parser, which must stay light
    import torch

    from geoadapt.demos import generate_demos
    from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
    from geoadapt.tasks import TARGET_GOAL, CarGoal

    torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(args.seed)
    bases = []
    for _ in range(3):
        base = GaussianMLPPolicy(PolicyConfig.of_task(CarGoal))  # the bench is CarGoal's
        for p in base.parameters():
            with torch.no_grad():
                p.copy_(torch.randn(p.shape, generator=gen) * 0.3)
        bases.append(base.freeze())
    demos = generate_demos(TARGET_GOAL, args.demo_timesteps, args.seed)
    known = cem_classes()
    if args.target_class != "all" and args.target_class not in known:
        raise UsageError(f"--target-class: {args.target_class!r} is not a class CEM searches (known: "
                         f"{', '.join(known)}, all)")
    classes = known if args.target_class == "all" else (args.target_class,)
    results = {name: _bench_class(name, bases, demos, gen, args) for name in classes}
    return {
        "population": args.population,
        "rows_per_member": min(args.minibatch, args.demo_timesteps),
        "threads": args.threads,
        "classes": results,
        "speedup_min": min(r["speedup"] for r in results.values()),
        "same_numbers": all(r["same_numbers"] for r in results.values()),
    }


def _bench_class(name: str, bases, demos, gen, args: argparse.Namespace) -> dict:
    import torch  # imported here, as in run

    from geoadapt.adapters import build_adapter
    from geoadapt.losses import ROWS_PER_CHUNK, default_objective, demo_batch

    adapter = build_adapter(name, bases, 0, seed=args.seed)
    batch = demo_batch(demos, adapter)
    rows = batch.rows(torch.randperm(len(batch), generator=gen)[: args.minibatch])
    objective = default_objective(adapter, None)
    pop = adapter.get_flat() + 0.3 * torch.randn((args.population, adapter.num_params), generator=gen)
    batched = objective.population_losses(adapter, rows, pop)
    looped = objective.population_losses_loop(adapter, rows, pop)
    t_batched = best_mean(lambda: objective.population_losses(adapter, rows, pop), args.repeats)
    t_loop = best_mean(lambda: objective.population_losses_loop(adapter, rows, pop), args.repeats)
    # every member's rows under one parameter set, chunked as the batched call is
    members_per_chunk = max(1, ROWS_PER_CHUNK // len(rows))
    chunks = [rows.rows(torch.arange(len(rows)).repeat(min(members_per_chunk, len(pop) - i)))
              for i in range(0, len(pop), members_per_chunk)]
    with torch.no_grad():
        t_pass = best_mean(lambda: [objective(adapter, c) for c in chunks], args.repeats)
    return {
        "params_per_member": adapter.num_params,
        "batched_s": t_batched,
        "loop_s": t_loop,
        "speedup": t_loop / t_batched,
        "one_pass_s": t_pass,
        "speedup_ceiling_unshared": t_loop / t_pass,
        "max_abs_diff": float((batched - looped).abs().max()),
        "same_numbers": bool(torch.allclose(batched, looped, rtol=1e-4, atol=1e-4)),
    }
