"""The MLflow run layout of a sweep, in one place: every run tag geoadapt writes (one constant each, in the
``geoadapt.`` namespace, as MLflow keeps its own in ``mlflow/utils/mlflow_tags.py``), the MLflow tags it sets, the
roles a run plays, and the params the layout adds to a run beside its config. Every writer (the sweep's tracker, its
callback, the registry) and every reader (the report, ``load_adapter``, ``geoadapt ui``) imports them from here.

A sweep is one experiment::

    sweep run          role sweep: the spec, the outcome; parent of every trial
    ├── trial run      role trial: one config and seed (or a seed group whose seeds have no runs of their own)
    └── group run      role group: one config over ``seeds.per_trial`` seeds, its aggregate metric
        ├── seed run   role seed: one seed of the group, its own metrics
        └── ...

What a configuration scored is read from the trial runs and the seed runs (:data:`SCORED_ROLES`): a group run holds
an aggregate of its seeds, so reading it beside them would count each seed twice.
"""

from __future__ import annotations

from enum import StrEnum


class Role(StrEnum):
    """What a run is in the sweep's layout (the value of :data:`ROLE`)."""

    SWEEP = "sweep"
    TRIAL = "trial"
    GROUP = "group"
    SEED = "seed"


#: The roles whose runs each hold one seed's scores of one configuration: what the report reads.
SCORED_ROLES = frozenset({Role.TRIAL, Role.SEED})

# -- geoadapt's own tags ---------------------------------------------------------------------------------------------
#: the run's :class:`Role`
ROLE = "geoadapt.role"
#: the sweep's name (the parent run; a registered model version: the sweep it won)
SWEEP = "geoadapt.sweep"
#: the sweep spec's hash and the code version that ran it (the parent run)
SPEC_HASH = "geoadapt.spec_hash"
CODE_VERSION = "geoadapt.code_version"
#: how the sweep ended: finished, cancelled, interrupted, ... (the parent run)
OUTCOME = "geoadapt.outcome"
#: the git commit and whether the tree was dirty, and ``geoadapt.version.<package>`` per package (the parent run)
GIT_COMMIT = "geoadapt.git_commit"
GIT_DIRTY = "geoadapt.git_dirty"
VERSION_PREFIX = "geoadapt.version."
#: the token a run is created with, by which a resumed sweep finds a run its dead driver created
CREATE_TOKEN = "geoadapt.create_token"
#: a trial's stable key in the sweep (trial, group and seed runs)
TRIAL_KEY = "geoadapt.trial_key"
#: a seed run's place in its group
SEED_INDEX = "geoadapt.seed_index"
#: the sweep's parent run id on a seed run (its MLflow parent is its group)
SWEEP_RUN_ID = "geoadapt.sweep_run_id"
#: Tune's id of the trial
TUNE_TRIAL_ID = "geoadapt.tune_trial_id"
#: the config fields filled in from defaults (comma-separated), not given by the spec
DEFAULTED = "geoadapt.defaulted"
#: retries of a trial, its error, an early stop, a diverged fit and the metrics that came out NaN
RETRIES = "geoadapt.retries"
ERROR = "geoadapt.error"
EARLY_STOPPED = "geoadapt.early_stopped"
DIVERGED = "geoadapt.diverged"
NAN_METRICS = "geoadapt.nan_metrics"
#: ``geoadapt.info.<key>``: what the trial chose and used (``TrialResult.info``), one tag a key
INFO_PREFIX = "geoadapt.info."
#: the share key of the sweep's saved runs-table view in MLflow's UI (the parent run; :func:`view_key`)
VIEW_KEY = "geoadapt.view_key"
#: a registered model version's winner: its trial, rank, metric, value, the config's mean and its seeds
TRIAL = "geoadapt.trial"
RANK = "geoadapt.rank"
METRIC = "geoadapt.metric"
VALUE = "geoadapt.value"
CONFIG_MEAN = "geoadapt.config_mean"
SEEDS = "geoadapt.seeds"

# -- MLflow's tags that geoadapt sets or reads ---------------------------------------------------------------------
#: a run's parent (MLflow nests runs by it)
PARENT_RUN_ID = "mlflow.parentRunId"
#: the markdown MLflow's UI shows as a run's description
NOTE = "mlflow.note.content"
#: the experiment's kind, which decides the page MLflow 3's UI opens it on
EXPERIMENT_KIND = "mlflow.experimentKind"
CUSTOM_MODEL_DEVELOPMENT = "custom_model_development"
#: the experiment tags under which MLflow's UI (3.18) keeps the runs table's saved views, one a key: the value is
#: the view's envelope (:mod:`geoadapt.mlflow.view`), ``?viewStateShareKey=<key>`` opens it
SHARED_VIEW_PREFIX = "mlflow.sharedViewState."

# -- params the layout adds to a run beside its config ---------------------------------------------------------------
#: the trial's key (trial, group and seed runs)
TRIAL_KEY_PARAM = "trial_key"
#: a seed group's seeds, their number and how they are aggregated (group and seed runs), a seed's place in the
#: group and the group's run id (seed runs)
GROUP_PARAMS = ("seeds", "seeds_per_trial", "seeds_aggregate")
SEED_INDEX_PARAM = "seed_index"
GROUP_RUN_ID_PARAM = "group_run_id"
#: Every param of a run that says where it sits in the layout rather than what its trial was configured with.
LAYOUT_PARAMS = frozenset({TRIAL_KEY_PARAM, *GROUP_PARAMS, SEED_INDEX_PARAM, GROUP_RUN_ID_PARAM})


def view_key(created_ms: int, token: str) -> str:
    """The share key of a sweep's view: the form the UI gives its own (milliseconds since the epoch, then eight
    lowercase letters or digits), from when the sweep started and 8 characters of a fresh random hex ``token``, so
    that each sweep of an experiment has its own; the parent run records it (:data:`VIEW_KEY`), so a resumed sweep
    keeps it."""
    return f"{int(created_ms)}{token[:8].lower()}"


def view_tag(key: str) -> str:
    """The experiment tag that holds the saved view ``key``."""
    return f"{SHARED_VIEW_PREFIX}{key}"


def role_filter(role: Role) -> str:
    """The MLflow search filter of the runs of ``role``."""
    return f"tags.`{ROLE}` = '{role}'"
