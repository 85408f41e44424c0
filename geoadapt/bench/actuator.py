"""``geoadapt bench actuator``: why action alignment fails or holds under a changed actuator, member by member.

For every ensemble member (one per base) of ``action_align`` on one demo set, with the trial's own pieces (the
demos, the class's loss, its prior, the optimisers, the state evidence and the evaluation): the loss and the success
of T = identity, of the class's prior alone (the actuator symmetry it finds) and of ``--exact A,..;b,..`` when given,
and of each optimiser's fit from the identity and from the prior (its loss, success and A's diagonal); the member's
state evidence (``end``: the demo's goal in spreads of the base's own). Then which member each rule keeps: the
lowest-loss fit (``train``) and the trial's default (``states``). Success over ``--episodes`` evaluation episodes of
the trial's evaluation; no interaction counts as the trial's (this is a diagnosis, not a method).
"""

from __future__ import annotations

import argparse
from typing import Any

from geoadapt.commands._args import add_task_argument, positive_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_task_argument(p)
    p.add_argument("--goal", default=None, help="the target goal (default: the task's)")
    p.add_argument("--demo-timesteps", type=positive_int, default=500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=positive_int, default=100, help="evaluation episodes of each map")
    p.add_argument("--optimisers", default="sgd,cem", help="comma-separated optimisers to fit with (default sgd,cem)")
    p.add_argument("--exact", default=None, metavar="DIAG;B",
                   help="a map to score too, its diagonal of A and its b: e.g. '-1,1,1;0.083,0,0'")


def _vector(text: str) -> list[float]:
    return [float(v) for v in text.split(",")]


def _score(adapter, objective, batch, config, episodes: int) -> dict[str, Any]:
    """The adapter's loss on the demos and its success over ``episodes`` of the trial's evaluation."""
    import torch

    from geoadapt.evaluation import evaluate

    with torch.no_grad():
        loss = float(objective(adapter, batch))
    adapter.eval()
    success = evaluate(adapter, config.goal, episodes=episodes, task=config.task, **config.eval_kwargs)
    return {"loss": round(loss, 4), "success": float(success["eval/success_rate"])}


def _fit(adapter, start, objective, batch, demos, config, optimiser: str, episodes: int,
         prior: bool) -> dict[str, Any]:
    """The optimiser's fit of ``adapter`` from the parameters ``start``, scored (:func:`_score`), with A's diagonal."""
    from geoadapt.optim import OPTIMISERS
    from geoadapt.optim.base import Budget, FitContext

    adapter.set_flat(start)
    context = FitContext(goal=config.goal, demos=demos, batch=batch, objective=objective, seed=config.seed,
                         prior_fitted=prior and adapter.refines_prior, task=config.task, env=config.env_kwargs)
    OPTIMISERS[optimiser](config.optim).fit(adapter, context, Budget(demo_timesteps=len(demos)))
    out = _score(adapter, objective, batch, config, episodes)
    return {**out, "A_diag": [round(float(v), 3) for v in adapter.A.detach().diagonal()]}


def _member(index: int, entries, demos, config, args, fitter) -> dict[str, Any]:
    """One member's row (module docstring)."""
    import torch

    from geoadapt.adapters import build_adapter
    from geoadapt.losses import default_objective, demo_batch

    adapter = build_adapter(config.target_class, [e.policy for e in entries], index, seed=config.seed,
                            fields=config.class_fields(), task=config.task_spec)
    objective, batch = default_objective(adapter, None), demo_batch(demos)
    identity = adapter.get_flat().clone()
    row: dict[str, Any] = {"end": fitter.evidence(index, demos).score_of(None, None)["end"],
                           "identity": _score(adapter, objective, batch, config, args.episodes)}
    if args.exact:
        diag, b = (_vector(part) for part in args.exact.split(";"))
        adapter.set_flat(adapter.action_map_flat(torch.diag(torch.tensor(diag))[None], torch.tensor([b]))[0])
        row["exact"] = _score(adapter, objective, batch, config, args.episodes)
    adapter.set_flat(identity)
    found = adapter.fit_prior(objective, batch, torch.Generator().manual_seed(config.seed), config.task_spec.geometry)
    prior = adapter.get_flat().clone()
    row["prior"] = {**_score(adapter, objective, batch, config, args.episodes), "map": found}
    for opt in args.optimisers.split(","):
        row[f"{opt}_from_identity"] = _fit(adapter, identity, objective, batch, demos, config, opt, args.episodes,
                                           prior=False)
        row[f"{opt}_from_prior"] = _fit(adapter, prior, objective, batch, demos, config, opt, args.episodes,
                                        prior=True)
    return row


def run(args: argparse.Namespace) -> dict:
    # imported here: the command line imports every bench module to build its parser, which must stay light
    import torch

    from geoadapt.policies.store import load_store
    from geoadapt.tasks import get_task
    from geoadapt.trial import TrialConfig
    from geoadapt.trial.members import MemberFitter, trial_demos
    from geoadapt.trial.selection import OWN_GOAL_END

    torch.set_num_threads(1)
    task = get_task(args.task)
    fields: dict[str, Any] = {"target_class": "action_align", "optimiser": "sgd", "task": args.task,
                              "env": dict(args.env), "demo_timesteps": args.demo_timesteps, "seed": args.seed}
    if args.goal is not None:
        fields["goal"] = task.parse_goal(args.goal)
    config = TrialConfig(**fields)
    entries, demos = load_store(config.store), trial_demos(config)
    fitter = MemberFitter(config, entries, None, None, [], None, None)  # its state evidence only
    members = {e.name: _member(i, entries, demos, config, args, fitter) for i, e in enumerate(entries)}
    # the lowest-loss fit (from the identity: the rule a class without a prior had under changed dynamics), and the
    # member whose base goes where the demo goes (the default's, kept through its prior; None: none, the loss rules)
    keeps = {f"lowest loss ({opt} from the identity)": min(members, key=lambda k: members[k][
        f"{opt}_from_identity"]["loss"]) for opt in args.optimisers.split(",")}
    own = [k for k, m in members.items() if m["end"] <= OWN_GOAL_END]
    return {"goal": list(config.goal), "env": config.env_kwargs, "demo_timesteps": len(demos), "seed": config.seed,
            "episodes": args.episodes, "members": members,
            "keeps": {**keeps, "goes where the demo goes": own[0] if own else None}}

