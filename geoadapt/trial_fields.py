"""The trial's fields, declared once: :class:`TrialFields`, each field with its type, its default, its docstring and
the checks that need no registry (ranges, the task's goal and parameters, the ``adapter:`` section's flat aliases).

:class:`geoadapt.trial.TrialConfig` is these fields plus the checks against the target classes and optimisers
(:data:`geoadapt.adapters.ADAPTERS`, :data:`geoadapt.optim.OPTIMISERS`). This module imports neither registry (nor
torch), so that ``geoadapt adapt`` builds its flags from these declarations, their docstrings as the flags' help,
without loading them. Each check is a function named in its field's type (``Annotated[..., AfterValidator(f)]``):
an error names the field and the reason.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import pydantic
from pydantic import AfterValidator

from geoadapt.tasks import DEFAULT_TASK, TaskError, get_task

#: The trial's flat fields that belong to a target class (``Adapter.fields_model``): each applies to the classes
#: whose fields model declares it.
CLASS_FIELDS = ("demo_noise", "epsilon", "alpha", "prior")


# -- the checks of one field ------------------------------------------------------------------------------------
def non_negative(v: int | None, info: pydantic.ValidationInfo) -> int | None:
    if v is not None and v < 0:
        raise ValueError(f"{info.field_name} must be >= 0, got {v}")
    return v


def positive(v: int | None, info: pydantic.ValidationInfo) -> int | None:
    if v is not None and v < 1:
        raise ValueError(f"{info.field_name} must be >= 1, got {v}")
    return v


def unit_interval(v: float | None, info: pydantic.ValidationInfo) -> float | None:
    if v is not None and not (0.0 <= v <= 1.0):
        raise ValueError(f"{info.field_name} must be in [0, 1], got {v}")
    return v


def noise_std(v: float | None, info: pydantic.ValidationInfo) -> float | None:
    if v is not None and not (v >= 0.0 and math.isfinite(v)):
        raise ValueError(f"{info.field_name} must be a finite std >= 0, got {v}")
    return v


def known_task(v: str) -> str:
    try:
        get_task(v)
    except TaskError as exc:
        raise ValueError(str(exc)) from None
    return v


def task_goal(v: tuple[float, ...], info: pydantic.ValidationInfo) -> tuple[float, ...]:
    if "task" not in info.data or not v:
        return v  # the task is invalid (its own error says so), or no goal: a recording's trial (default_goal)
    return get_task(info.data["task"]).check_goal(v)


def task_params(v: dict[str, Any], info: pydantic.ValidationInfo) -> dict[str, Any]:
    if "task" in info.data:
        get_task(info.data["task"]).env_kwargs(v, label=info.field_name)  # ValueError naming the parameter
    return v


def demo_source(v: str | None) -> str | None:
    """A SOURCE's form (whether it exists is for the trial that reads it: a saved config still loads)."""
    if v is not None:
        from geoadapt.demo_sources import DemoSourceError, check_form  # numpy, no torch

        try:
            check_form(v)
        except DemoSourceError as exc:
            raise ValueError(str(exc)) from None
    return v


NonNegativeInt = Annotated[int, AfterValidator(non_negative)]
PositiveInt = Annotated[int, AfterValidator(positive)]
UnitFloat = Annotated[float, AfterValidator(unit_interval)]
NoiseStd = Annotated[float, AfterValidator(noise_std)]
TaskName = Annotated[str, AfterValidator(known_task)]
TaskGoal = Annotated[tuple[float, ...], AfterValidator(task_goal)]
TaskParams = Annotated[dict[str, float | int], AfterValidator(task_params)]
DemoSource = Annotated[str | None, AfterValidator(demo_source)]
Settings = dict[str, float | int | str | bool]


# -- the checks of the whole record, before the fields' -----------------------------------------------------------
def default_goal(data: Any) -> Any:
    """An absent or empty goal is the task's default target (an unknown task is the task field's error), except in a
    trial that learns from a recording (``demo_source``): there the goal is only where the evaluation is scored,
    the recording's own where it names one (:func:`geoadapt.trial.members.trial_demos`)."""
    if isinstance(data, dict) and not data.get("goal") and not data.get("demo_source"):
        try:
            data = {**data, "goal": get_task(data.get("task", DEFAULT_TASK), require=False).target_goal}
        except TaskError:
            pass
    return data


def flat_aliases(data: Any) -> Any:
    """The flat class fields and the ``adapter:`` section are one record: a flat field given goes into the section
    and a section's value of a flat field shows flat too (the same value either way)."""
    if not isinstance(data, dict) or not isinstance(data.get("adapter", {}), dict):
        return data
    section = dict(data.get("adapter") or {})
    for name in CLASS_FIELDS:
        flat, inner = data.get(name), section.get(name)
        if flat is not None and inner is not None and flat != inner:
            raise ValueError(f"{name} {flat!r} and adapter.{name} {inner!r}: give one")
        if flat is not None:
            section[name] = flat
    flat_values = {n: section[n] for n in CLASS_FIELDS if n in section}
    return {**data, **flat_values, "adapter": section}


def beyond_the_flat(section: dict[str, Any]) -> dict[str, Any]:
    """The ``adapter:`` section as dumped: what the flat fields do not hold (a plugin class's own), each value once."""
    return {k: v for k, v in section.items() if k not in CLASS_FIELDS}


class TrialFields(pydantic.BaseModel, extra="forbid", frozen=True, use_attribute_docstrings=True):
    """The fields of one trial (:class:`geoadapt.trial.TrialConfig` adds the registries' checks)."""

    target_class: str
    """target policy class, a name in :data:`geoadapt.adapters.ADAPTERS`: obs_align, hard_switch, scratch, ..."""
    optimiser: str
    """optimiser, a name in :data:`geoadapt.optim.OPTIMISERS`: cem, sgd, bc, awr, ppo, ..."""
    task: TaskName = DEFAULT_TASK
    """the task (:mod:`geoadapt.tasks`): a registered name (``cargoal``, ``sawyer_reach``) or ``module:Class``"""
    goal: TaskGoal = ()
    """target goal, the task's ``goal_dim`` numbers (CarGoal: (x, y) in metres; default, or empty: the task's target;
    with ``demo_source``: only where the evaluation is scored, default the goal the recording names)"""
    demo_timesteps: NonNegativeInt = 2000
    """demo timesteps: the expert's, or a recording's first (>= 0; ignored, recorded as 0, by an optimiser that
    learns from no demos)"""
    demo_episodes: PositiveInt | None = None
    """demo episodes, whole ones (>= 1): the expert's, or a recording's first; the demos' size in episodes instead
    of ``demo_timesteps``, which it replaces (learning from one or two demonstrations)"""
    demo_source: DemoSource = None
    """recorded demonstrations to learn from instead of the task's expert (:mod:`geoadapt.demo_sources`): a geoadapt
    npz file or a directory of them, ``minari:DATASET_ID``, a LeRobot v3 dataset directory; the recording's first
    ``demo_timesteps`` timesteps or ``demo_episodes`` episodes, and ``goal`` only where the evaluation is scored
    (absent: the goal the recording names; none: the trial fits and reports no success)"""
    clip_actions: bool = False
    """clip a recording's actions that lie outside the task's action box (recorded in the run) instead of refusing
    the recording"""
    selection: Literal["states", "train", "held_out", "cross_val"] = "states"
    """model selection: ``states`` keeps the ensemble member whose base's own episodes the demo's states look most
    like under its observation map (:mod:`geoadapt.evidence`; near-equal evidence: the lower training loss), and
    each member's prior alone unless the optimiser's fit shows better state evidence (a goal-reaching task; an
    optimiser that learns from no demos: ``train``); ``train`` keeps the ensemble member of lowest training loss;
    ``held_out`` fits on all but
    a quarter of the demo episodes (of the last quarter of the one episode there is) and on the rest chooses the
    member, and whether the optimiser's fit beats the class's prior alone (obs_align's rigid T), by held-out loss;
    ``cross_val`` makes the same two choices by the held-out loss summed over 4 folds of the episodes (each held
    out once; one fold per episode below 4; a single episode: ``held_out``'s one split). Either way the chosen
    member is then fitted again, the same way, on every demo"""
    seed: NonNegativeInt = 0
    """seed of the demos, the adapter's init and the optimiser"""
    demo_noise: NoiseStd | None = None
    """std of the demonstrator's DART action noise (:mod:`geoadapt.demos`; default: the class's own, 0.5 for the
    switching classes, 0 for every other class)"""
    epsilon: UnitFloat | None = None
    """hysteresis of hard_switch, in [0, 1] (default: its own, 0)"""
    alpha: UnitFloat | None = None
    """weight of the posterior term of the switching loss, in [0, 1] (switching classes; default: their own, 0.9)"""
    prior: Literal["states", "rigid", "identity"] | None = None
    """obs_align's initialisation: ``states`` (default) the rigid motion under which the demo's states look like the
    base's own episodes (:mod:`geoadapt.evidence`), ``rigid`` the rigid motion of lowest imitation loss
    (:mod:`geoadapt.adapters.rigid`), ``identity`` starts the optimiser from T = identity"""
    env_steps: NonNegativeInt | None = None
    """env-step budget of an optimiser that steps the env (awr, ppo; default: the optimiser's own)"""
    iterations: PositiveInt | None = None
    """optimiser iterations (default: the optimiser's own)"""
    optim: Settings = {}
    """optimiser settings, validated by the optimiser's settings model"""
    adapter: Settings = {}
    """the target class's own fields (``Adapter.fields_model``: obs_align's ``prior``, hard_switch's ``epsilon``, a
    plugin class's own), validated by that model; ``epsilon``, ``alpha``, ``prior`` and ``demo_noise`` may also be
    given flat, as aliases of this section"""
    env: TaskParams = {}
    """the task's parameters (``Task.params_model``; CarGoal: its physics, actuator, start distribution and time
    limit) for the demos, the training rollouts and the evaluation; absent keys keep the env's defaults"""
    eval_env: TaskParams = {}
    """parameters the evaluation alone changes, over ``env`` (generalisation to dynamics the demos never saw)"""
    eval_episodes: PositiveInt = 100
    """evaluation episodes"""
    eval_every: PositiveInt | None = None
    """also evaluate every N optimiser iterations during training (success over training, the paper's Fig. 3),
    reported as ``eval/success_rate`` and ``eval/switch_rate`` at that step; default: only at the end"""
    train_eval_episodes: PositiveInt = 20
    """episodes of each evaluation during training"""
    base_policies: str | None = None
    """base-policy store directory (default: the task's shipped store)"""

    @pydantic.model_validator(mode="before")
    @classmethod
    def _before_the_fields(cls, data: Any) -> Any:
        return default_goal(flat_aliases(data))

    @pydantic.field_serializer("adapter")
    def _section_beyond_the_flat(self, section: dict[str, Any]) -> dict[str, Any]:
        return beyond_the_flat(section)
