"""One adaptation trial: bases -> demos -> fit -> evaluation, with no Ray and no MLflow.

``run_trial(config)`` (:mod:`geoadapt.trial.run`) is what ``geoadapt adapt`` and every sweep trial call:

* :mod:`geoadapt.trial.config`: :class:`TrialConfig`, the trial's fields, validated;
* :mod:`geoadapt.trial.members`: the ensemble's members, each fitted (its class's prior first, then the optimiser);
* :mod:`geoadapt.trial.selection`: which member is kept, and its fit or its prior, one object per mode;
* :mod:`geoadapt.trial.artifacts`: the files a trial writes.

* members (``Adapter.members``): a single-base class uses the paper's ensemble, one adapter fitted per base
  policy; switching classes are fitted once over all bases, a class with no base once with none.
* the class's own fields (``Adapter.fields_model``): ``epsilon``, ``alpha``, ``prior`` and ``demo_noise`` apply to
  the classes whose model declares them and take its defaults when None (:meth:`TrialConfig.resolved`). The
  switching classes learn from demos with DART noise in the demonstrator (``demo_noise`` 0.5 for them, 0 for
  every other class: :mod:`geoadapt.demos`).
* demos (``Optimiser.learns_from_demos``): an optimiser that learns from env steps alone gets none and records 0.
"""

from geoadapt.optim.base import Report
from geoadapt.results import TrialResult
from geoadapt.trial.artifacts import ADAPTER_FILE, CONFIG_FILE, render_episode, write_artifacts
from geoadapt.trial.config import CLASS_FIELDS, TrialConfig, optimisers, pair_reason, target_classes
from geoadapt.trial.members import Ensemble, Member, MemberFitter, held_out_choice, held_out_scores, trial_demos
from geoadapt.trial.run import EVAL_METRICS, evaluate_best, run_trial, trial_info
from geoadapt.trial.selection import SELECTIONS, Selection, fit_ensemble

__all__ = ["ADAPTER_FILE", "CLASS_FIELDS", "CONFIG_FILE", "EVAL_METRICS", "SELECTIONS", "Ensemble", "Member",
           "MemberFitter", "Report", "Selection", "TrialConfig", "TrialResult", "evaluate_best", "fit_ensemble",
           "held_out_choice", "held_out_scores", "optimisers", "pair_reason", "render_episode", "run_trial",
           "target_classes", "trial_demos", "trial_info", "write_artifacts"]
