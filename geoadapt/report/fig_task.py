"""Fig. 2: a task's adapted trajectory, with the base goals and the target."""

from __future__ import annotations

import json
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from geoadapt.report.draw import _save, subplots, wrap
from geoadapt.report.runs import SUCCESS, TrialRun
from geoadapt.tasks import TaskError, get_task


def fig_task(task: str, trajectory: Sequence[Sequence[float]] | None, goal: Sequence[float], path: Path,
             label: str = "") -> Path:
    """Fig. 2 saved to ``path``."""
    return _save(figure_task(task, trajectory, goal, label), path)


def figure_task(task: str, trajectory: Sequence[Sequence[float]] | None, goal: Sequence[float], label: str = ""):
    """A task's adapted trajectory: on the task's own scene where it draws one (``Task.trajectory_frame``:
    CarGoal's arena), else seen from above; the base goals and the target with it."""
    try:
        spec = get_task(task, require=False)
    except TaskError:
        spec = None
    drawn = spec.trajectory_frame(trajectory, goal) if spec is not None else None
    fig, axes = subplots(1, 1, 5.2, 5.6)
    ax = axes[0][0]
    if drawn is not None:
        ax.imshow(drawn[0], extent=drawn[1])
    else:
        if trajectory:
            path_xy = np.asarray(trajectory, dtype=float)[:, :2]
            ax.plot(path_xy[:, 0], path_xy[:, 1], color="k", lw=1.2, label="adapted policy")
            ax.plot(*path_xy[0], "ko", ms=4)
        for g in spec.base_goals if spec is not None else ():
            ax.plot(g[0], g[1], "o", color="tab:blue", ms=9)
        if len(goal) >= 2:  # an unknown task and no run naming its goal: no target to mark
            ax.plot(goal[0], goal[1], "o", color="tab:green", ms=11)
        ax.set_aspect("equal")
    ax.set_title(wrap(f"{task}: base goals (blue), target (green)\n{label}", 5.0, 9), fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return fig



def _trajectory_of(client: Any, trials: Sequence[TrialRun]) -> tuple[list | None, TrialRun | None]:
    """The evaluation trajectory artifact of the best complete run that has one (the classes that ask to be drawn
    first, ``Adapter.report_trajectory_first``: the alignments)."""
    ranked = sorted(trials, key=lambda t: (not t.drawn_first, -t.metrics.get(SUCCESS, 0.0)))
    for trial in ranked[:20]:
        try:
            names = {a.path for a in client.list_artifacts(trial.run_id)}
            if "trajectory.json" not in names:
                continue
            with tempfile.TemporaryDirectory() as tmp:
                local = client.download_artifacts(trial.run_id, "trajectory.json", tmp)
                return json.loads(Path(local).read_text()), trial
        except Exception:  # noqa: BLE001 - an unreadable artifact only means no trajectory to draw
            continue
    return None, None


