"""The report as a list of sections: each figure says whether it applies to the runs at hand and how it draws;
:func:`write_report` walks the list, then writes ``results.md`` (whose tables are sections too:
:data:`geoadapt.report.tables.TABLES`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from geoadapt.files import atomic_open
from geoadapt.report import fig_conditions, fig_efficiency, fig_switching
from geoadapt.report.draw import save
from geoadapt.report.fig_task import _trajectory_of, figure_task
from geoadapt.report.runs import TrialRun, load_sweep_runs
from geoadapt.report.tables import results_table
from geoadapt.tasks import TaskError, get_task

#: ``on_figure(file_name, figure)``: called with each figure that is about to be written (its empty panels gone)
FigureHook = Callable[[str, Any], None]


@dataclass(frozen=True)
class FigureInputs:
    """What the figures read: the complete runs of the one task they show, and Fig. 2's trajectory."""

    trials: Sequence[TrialRun]
    task: str
    trajectory: list | None = None
    goal: tuple[float, ...] = ()
    label: str = "no trajectory logged"


@dataclass(frozen=True)
class FigureSection:
    """One figure: its file (``{task}`` in it names the task), whether it applies, and how it is drawn."""

    file: str
    applies: Callable[[FigureInputs], bool]
    draw: Callable[[FigureInputs], Any]

    def file_name(self, inputs: FigureInputs) -> str:
        return self.file.format(task=inputs.task.replace(":", "_").replace(".", "_"))


FIGURES: list[FigureSection] = [
    FigureSection("fig1_sample_efficiency.png", lambda i: fig_efficiency.applies(i.trials),
                  lambda i: fig_efficiency.figure_sample_efficiency(i.trials)),
    FigureSection("fig2_{task}.png", lambda i: True, lambda i: figure_task(i.task, i.trajectory, i.goal, i.label)),
    FigureSection("fig3_switching_training.png", lambda i: fig_switching.applies_training(i.trials),
                  lambda i: fig_switching.figure_switching_training(i.trials)),
    FigureSection("fig4_switch_rate.png", lambda i: fig_switching.applies_switch_rate(i.trials),
                  lambda i: fig_switching.figure_switch_rate(i.trials)),
    FigureSection("fig5_generalisation.png", lambda i: fig_conditions.applies(i.trials),
                  lambda i: fig_conditions.figure_generalisation(i.trials)),
]


def write_figures(inputs: FigureInputs, out: Path, on_figure: FigureHook | None = None) -> list[Path]:
    """Every figure that applies, written into ``out`` (a figure left with nothing drawn is not written)."""
    files = []
    for section in FIGURES:
        if not section.applies(inputs):
            continue
        name = section.file_name(inputs)
        inspect = (lambda fig, name=name: on_figure(name, fig)) if on_figure is not None else None
        saved = save(section.draw(inputs), out / name, inspect=inspect)
        files += [saved] if saved is not None else []
    return files


def _target_goal(task: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in get_task(task, require=False).target_goal)
    except (TaskError, AttributeError):
        return ()


def figure_inputs(client: Any, runs) -> FigureInputs:
    """The figures' task (that of the trajectory drawn, else the first) and its complete runs."""
    trajectory, traj_run = _trajectory_of(client, runs.complete)
    task = traj_run.task if traj_run is not None else runs.tasks[0]
    goal = _target_goal(task)
    if traj_run is not None and traj_run.params.get("goal") is not None:
        goal = tuple(float(v) for v in traj_run.params["goal"].split(","))
    label = f"{traj_run.method} ({traj_run.name})" if traj_run is not None else "no trajectory logged"
    return FigureInputs(runs.of_task(task).complete, task, trajectory, goal, label)


def write_report(client: Any, experiment: str, out: Path, log_to_parent: bool = True,
                 on_figure: FigureHook | None = None) -> dict[str, Any]:
    """Read the experiment, write the figures that apply and ``results.md`` into ``out``, log them to the parent
    run(s). ``on_figure``: called with each figure before it is saved (a test inspects them)."""
    runs = load_sweep_runs(client, experiment)
    out.mkdir(parents=True, exist_ok=True)
    inputs = figure_inputs(client, runs)
    files = write_figures(inputs, out, on_figure)
    table = out / "results.md"
    with atomic_open(table) as f:
        f.write(results_table(runs))
    files.append(table)
    if log_to_parent:
        for parent in runs.parent_run_ids:
            for path in files:
                client.log_artifact(parent, str(path), artifact_path="report")
    return {"experiment": experiment, "out": str(out), "files": [str(f) for f in files],
            "trials": len(runs.trials), "complete": len(inputs.trials), "incomplete": len(runs.incomplete),
            "parent_runs": runs.parent_run_ids}
