"""``geoadapt report``: the paper's figures and a results table, read from a sweep's MLflow runs.

Every number comes from an MLflow trial run (tag ``geoadapt.role = trial``) of the experiment; runs that
failed, were killed or lack a final metric are listed as such in the table, never silently dropped.

* ``fig1_sample_efficiency.png``: success rate against demo timesteps, one line per class x optimiser, the mean
  across seeds with a 95% bootstrap confidence band (``scipy.stats.bootstrap``), PPO from scratch marked at its
  env-step count (the paper's Fig. 1).
* ``fig2_cargoal.png``: a CarGoal frame with the base goals, the target goal and one adapted trajectory (Fig. 2).
* ``fig3_switching_training.png``: hard-switching success over training for each epsilon (Fig. 3).
* ``fig4_switch_rate.png``: switch rate (switches per step) against epsilon, soft switching for reference (Fig. 4).
* ``fig5_generalisation.png`` (an experiment over several task conditions: goals, ``env``, ``eval_env``): a panel
  per condition, a line per method against the demo size.
* ``results.md``: the best configuration per class, the demo timesteps each class x optimiser needs for >= 90%
  success, which method to trust (pairs at each demo size), and the runs that are missing or incomplete; over
  several task conditions, each method on each task, and geometry against learning from scratch on each, methods
  only ever compared on the same task.
"""


from __future__ import annotations

from pathlib import Path
from typing import Any

from geoadapt.files import atomic_open
from geoadapt.report.fig_efficiency import fig_sample_efficiency
from geoadapt.report.fig_generalisation import fig_generalisation
from geoadapt.report.fig_switching import fig_switch_rate, fig_switching_training
from geoadapt.report.fig_task import _trajectory_of, fig_task
from geoadapt.report.runs import SUCCESS, SWITCH_RATE, THRESHOLD, SweepRuns, TrialRun, load_sweep_runs
from geoadapt.report.shape import demos_needed, mean_ci, sample_efficiency
from geoadapt.report.tables import _fmt_config, results_table

__all__ = ["SUCCESS", "SWITCH_RATE", "THRESHOLD", "SweepRuns", "TrialRun", "_fmt_config", "demos_needed",
           "fig_generalisation", "fig_sample_efficiency", "fig_switch_rate", "fig_switching_training", "fig_task",
           "load_sweep_runs", "mean_ci", "results_table", "sample_efficiency", "write_report"]


def write_report(client: Any, experiment: str, out: Path, log_to_parent: bool = True) -> dict[str, Any]:
    """Read the experiment, write the figures and ``results.md`` into ``out``, log them to the parent run(s)."""
    runs = load_sweep_runs(client, experiment)
    out.mkdir(parents=True, exist_ok=True)
    trajectory, traj_run = _trajectory_of(client, runs.complete)
    task = traj_run.task if traj_run is not None else runs.tasks[0]
    complete = runs.of_task(task).complete  # the figures show one task (the tables every task, apart)
    goal: tuple[float, ...] = (21.213203435596427, 21.213203435596423)
    if traj_run is not None and traj_run.params.get("goal"):
        goal = tuple(float(v) for v in traj_run.params["goal"].split(","))
    label = f"{traj_run.method} ({traj_run.name})" if traj_run is not None else "no trajectory logged"
    files = [
        fig_sample_efficiency(complete, out / "fig1_sample_efficiency.png"),
        fig_task(task, trajectory, goal, out / f"fig2_{task.replace(':', '_').replace('.', '_')}.png", label),
        fig_switching_training(complete, out / "fig3_switching_training.png"),
        fig_switch_rate(complete, out / "fig4_switch_rate.png"),
    ]
    generalisation = fig_generalisation(complete, out / "fig5_generalisation.png")
    files += [generalisation] if generalisation is not None else []
    table = out / "results.md"
    with atomic_open(table) as f:
        f.write(results_table(runs))
    files.append(table)
    if log_to_parent:
        for parent in runs.parent_run_ids:
            for path in files:
                client.log_artifact(parent, str(path), artifact_path="report")
    return {"experiment": experiment, "out": str(out), "files": [str(f) for f in files],
            "trials": len(runs.trials), "complete": len(complete), "incomplete": len(runs.incomplete),
            "parent_runs": runs.parent_run_ids}
