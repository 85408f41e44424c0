"""Running a sweep on Ray: the runner (:mod:`.runner`), the thin trainable (:mod:`.trainable`), a trial's seeds
in lock step (:mod:`.group`) and their aggregates (:mod:`.seeds`), the shared actors (:mod:`.actors`) and the
Optuna searcher (:mod:`.search`). Importing this package imports Ray."""

from geoadapt.sweep.run.group import FaultPlan
from geoadapt.sweep.run.runner import SweepOutcome, init_ray, resume_sweep, run_sweep

__all__ = ["FaultPlan", "SweepOutcome", "init_ray", "resume_sweep", "run_sweep"]
