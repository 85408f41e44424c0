"""The spec: the typed model (:mod:`.model`), YAML loading with line numbers (:mod:`.load`), the search space
(:mod:`.space`), the checks (:mod:`.check`) and the plan (:mod:`.plan`, one :class:`TrialEntry` per trial).
Nothing here imports Ray or MLflow."""

from geoadapt.sweep.spec.entry import TrialEntry
from geoadapt.sweep.spec.load import LoadedSpec, load_spec, parse_spec
from geoadapt.sweep.spec.model import OPTUNA_ALGORITHMS, Objective, SpecError, SweepSpec
from geoadapt.sweep.spec.plan import Plan, plan_trials

__all__ = ["OPTUNA_ALGORITHMS", "LoadedSpec", "Objective", "Plan", "SpecError", "SweepSpec", "TrialEntry",
           "load_spec", "parse_spec", "plan_trials"]
