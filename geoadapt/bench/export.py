"""``geoadapt bench export``: actions per second of exported policies, each file run by its own runtime on one thread.

For every registered target class, an adapter over the task's shipped base-policy store (as built, untrained: the
cost of acting does not depend on the values of its parameters), or the one adapter ``--source`` names, is exported
in every format (:data:`geoadapt.export.FORMATS`) to a temporary directory and loaded back as a user would load it.
Per file: ``actions_per_s``, observations of ``--batch`` rows per call (a class with a state feeding its state back
each call), and ``batch1_calls_per_s``, one row per call (a robot's control loop); the best of ``--repeats``
timings. ``act_actions_per_s``: ``load_adapter(...).act`` on the same batches, for comparison. The issue's bar is
:data:`BAR` batched actions/s on one core; ``min_actions_per_s`` is the slowest file's figure.
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from geoadapt.bench.timing import best_mean, calls_in
from geoadapt.commands._args import add_task_argument, positive_int

#: Batched actions per second an exported policy must reach on one core.
BAR = 10_000


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source", default=None, metavar="SOURCE",
                   help="one trained adapter (artifacts directory, MLflow run id or models:/NAME@ALIAS) instead of "
                        "every class over the task's shipped store")
    p.add_argument("--tracking-uri", default=None, metavar="URI", help="MLflow tracking URI of --source")
    p.add_argument("--batch", type=positive_int, default=1024, metavar="N", help="rows per batched call")
    p.add_argument("--repeats", type=positive_int, default=3, help="timings of each file; the best is kept")
    add_task_argument(p)


def _best_rate(fn: Callable[[], Any], rows: int, repeats: int, seconds: float = 0.3) -> float:
    """Rows per second of ``fn`` (``rows`` per call): the best of ``repeats`` timings of about ``seconds`` each."""
    return rows / best_mean(fn, repeats, calls_in(fn, seconds))


def _untrained(task: Any) -> list[Any]:
    """One :class:`~geoadapt.loading.LoadedAdapter` per registered class, over ``task``'s shipped store."""
    from geoadapt.adapters import ADAPTERS, build_adapter
    from geoadapt.loading import LoadedAdapter
    from geoadapt.policies.store import load_store
    from geoadapt.trial import TrialConfig

    bases = [b.policy for b in load_store(task.store_path())]
    out = []
    for name in ADAPTERS:
        config = TrialConfig.model_validate({"target_class": name, "optimiser": "sgd", "task": task.name})
        adapter = build_adapter(name, bases, 0, task=task).eval()
        out.append(LoadedAdapter(adapter, config, {}, {}, f"{name} over {task.store_path()}"))
    return out


def _feeding_state(run: Callable, initial: Any) -> Callable[[Any], Any]:
    """``run`` called as a control loop calls it: the state it returned passed back in."""
    state = [initial]

    def call(obs: Any) -> Any:
        actions, state[0] = run(obs, state[0])
        return actions

    return call


def _rows(loaded: Any, batch: int, repeats: int, folder: Path) -> list[dict[str, Any]]:
    from geoadapt.export import FORMATS, export_adapter
    from geoadapt.export.policy import probe_observations

    obs_dim = int(loaded.config.task_spec.obs_dim)
    batched, single = probe_observations(obs_dim, batch, 1), probe_observations(obs_dim, 1, 1)
    rows = []
    for name, fmt in FORMATS.items():
        if fmt.missing():
            rows.append({"target_class": loaded.config.target_class, "format": name, "skipped": "missing " +
                         ", ".join(fmt.missing())})
            continue
        done = export_adapter(loaded, name, folder / f"{loaded.config.target_class}{fmt.suffix}")
        run = fmt.runner(Path(done["out"]))
        rates = {}
        for key, obs in (("actions_per_s", batched), ("batch1_calls_per_s", single)):
            initial = loaded.adapter.initial_state(len(obs))
            call = _feeding_state(run, None if initial is None else initial.numpy())
            rates[key] = _best_rate(lambda call=call, obs=obs: call(obs), len(obs), repeats)
        rows.append({"target_class": loaded.config.target_class, "format": name, **rates,
                     "max_abs_error": done["max_abs_error"], "bytes": done["bytes"]})
    rows.append({"target_class": loaded.config.target_class, "format": "act (geoadapt, in process)",
                 "actions_per_s": _best_rate(lambda: loaded.act(batched), batch, repeats)})
    return rows


def run(args: argparse.Namespace) -> dict[str, Any]:
    import torch

    from geoadapt.commands._args import task_of
    from geoadapt.loading import load_adapter

    torch.set_num_threads(1)
    adapters = [load_adapter(args.source, args.tracking_uri)] if args.source else _untrained(task_of(args))
    with tempfile.TemporaryDirectory(prefix="geoadapt-bench-export-") as tmp:
        rows = [r for loaded in adapters for r in _rows(loaded, args.batch, args.repeats, Path(tmp))]
    files = [r["actions_per_s"] for r in rows if "max_abs_error" in r]
    slowest = min(files) if files else None
    source = args.source or "every class, untrained, over the shipped store"
    return {"batch": args.batch, "threads": 1, "source": source, "rows": rows, "min_actions_per_s": slowest,
            "bar_actions_per_s": BAR, "meets_bar": slowest is not None and slowest >= BAR}
