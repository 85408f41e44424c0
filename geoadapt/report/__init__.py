"""``geoadapt report``: the paper's figures and a results table, read from a sweep's MLflow runs.

The report is a list of sections (:data:`write.FIGURES`, :data:`tables.TABLES`), each saying whether it applies to
the runs at hand: a figure or table with nothing to show is never written. Every number comes from an MLflow trial
run (tag ``geoadapt.role = trial``) of the experiment; runs that failed, were killed or lack a final metric are
listed as such in the table, never silently dropped.

* ``fig1_sample_efficiency.png``: success rate against the demo size, a panel per optimiser, a line per class, the
  mean across seeds with its 95% bootstrap interval where there are seeds to make one (``scipy.stats.bootstrap``),
  PPO from scratch marked at its env-step count (the paper's Fig. 1).
* ``fig2_cargoal.png``: a CarGoal frame with the base goals, the target goal and one adapted trajectory (Fig. 2).
* ``fig3_switching_training.png`` (hard-switching runs evaluated during training, ``eval_every``): success over
  training for each epsilon (Fig. 3).
* ``fig4_switch_rate.png`` (hard-switching runs): switch rate (switches per step) against epsilon, soft switching
  for reference (Fig. 4).
* ``fig5_generalisation.png`` (an experiment over several task conditions: goals, ``env``, ``eval_env``): a panel
  per condition, a line per method against the demo size.
* ``results.md``: the best configuration per class, the demo timesteps each class x optimiser needs for >= 90%
  success, which method to trust (pairs at each demo size), and the runs that are missing or incomplete; over
  several task conditions, each method on each task, and geometry against learning from scratch on each, methods
  only ever compared on the same task.
"""

from __future__ import annotations

from geoadapt.report.fig_conditions import fig_generalisation
from geoadapt.report.fig_efficiency import fig_sample_efficiency
from geoadapt.report.fig_switching import fig_switch_rate, fig_switching_training
from geoadapt.report.fig_task import fig_task
from geoadapt.report.runs import SUCCESS, SWITCH_RATE, THRESHOLD, SweepRuns, TrialRun, load_sweep_runs
from geoadapt.report.shape import NOMINAL, condition_text, demos_needed, mean_ci, sample_efficiency
from geoadapt.report.tables import TABLES, TableSection, _fmt_config, results_table
from geoadapt.report.write import FIGURES, FigureInputs, FigureSection, write_figures, write_report

__all__ = ["FIGURES", "NOMINAL", "SUCCESS", "SWITCH_RATE", "TABLES", "THRESHOLD", "FigureInputs", "FigureSection",
           "SweepRuns", "TableSection", "TrialRun", "_fmt_config", "condition_text", "demos_needed",
           "fig_generalisation", "fig_sample_efficiency", "fig_switch_rate", "fig_switching_training", "fig_task",
           "load_sweep_runs", "mean_ci", "results_table", "sample_efficiency", "write_figures", "write_report"]
