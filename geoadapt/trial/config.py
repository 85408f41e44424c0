"""The trial's configuration: :class:`TrialConfig`, every field validated, an error naming the field.

What a trial does with a target class and an optimiser it asks them (their traits and their own fields, declared in
their own files; the registries :data:`geoadapt.adapters.ADAPTERS` and :data:`geoadapt.optim.OPTIMISERS` are the only
lists of names).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

import pydantic

from geoadapt.adapters import ADAPTERS, Adapter, ClassFields
from geoadapt.evidence import goal_reaching_reason
from geoadapt.optim import OPTIMISERS
from geoadapt.optim.base import Optimiser
from geoadapt.tasks import DEFAULT_TASK, Task, TaskError, get_task

#: The trial's flat fields that belong to a target class (``Adapter.fields_model``): each applies to the classes
#: whose fields model declares it.
CLASS_FIELDS = ("demo_noise", "epsilon", "alpha", "prior")


def target_classes() -> tuple[str, ...]:
    """The registered target classes' names (:data:`geoadapt.adapters.ADAPTERS`), in registry order."""
    return tuple(ADAPTERS)


def optimisers() -> tuple[str, ...]:
    """The registered optimisers' names (:data:`geoadapt.optim.OPTIMISERS`), in registry order."""
    return tuple(OPTIMISERS)


def _known(names: tuple[str, ...]) -> str:
    return ", ".join(names)


def _owners(field_name: str) -> str:
    """The registered classes that have ``field_name`` among their own fields, for a message."""
    owners = [n for n, c in ADAPTERS.items() if field_name in c.fields_model.model_fields]
    return " and ".join([", ".join(owners[:-1]), owners[-1]] if len(owners) > 1 else owners) or "no class"


def pair_reason(target_class: str, optimiser: str) -> str | None:
    """Why ``optimiser`` cannot train ``target_class`` (None when the pair applies)."""
    if target_class not in ADAPTERS:
        return f"unknown target class {target_class!r} (known: {_known(target_classes())})"
    if optimiser not in OPTIMISERS:
        return f"unknown optimiser {optimiser!r} (known: {_known(optimisers())})"
    return OPTIMISERS[optimiser].pair_reason(ADAPTERS[target_class])


class TrialConfig(pydantic.BaseModel, extra="forbid", frozen=True):
    """One trial. Every field is validated; an error names the field and the reason."""

    target_class: str
    """target policy class, a name in :data:`geoadapt.adapters.ADAPTERS`"""
    optimiser: str
    """optimiser, a name in :data:`geoadapt.optim.OPTIMISERS`"""
    task: str = DEFAULT_TASK
    """the task (:mod:`geoadapt.tasks`): a registered name (``cargoal``, ``sawyer_reach``) or ``module:Class``"""
    goal: tuple[float, ...] = ()
    """target goal (CarGoal: (x, y) in metres); empty: the task's default target"""
    demo_timesteps: int = 2000
    """expert demo timesteps (>= 0; ignored, recorded as 0, by an optimiser that learns from no demos)"""
    demo_episodes: int | None = None
    """expert demo episodes, whole ones (>= 1): the demos' size in episodes instead of ``demo_timesteps``, which it
    replaces (learning from one or two demonstrations)"""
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
    seed: int = 0
    """seed of the demos, the adapter's init and the optimiser"""
    demo_noise: float | None = None
    """std of the demonstrator's DART action noise (:mod:`geoadapt.demos`; None: the class's default, 0.5 for the
    switching classes, 0 for every other class)"""
    epsilon: float | None = None
    """hysteresis of hard_switch, in [0, 1] (None: its default, 0)"""
    alpha: float | None = None
    """weight of the posterior term of the switching loss, in [0, 1] (switching classes; None: their default, 0.9)"""
    prior: Literal["identity", "rigid", "states"] | None = None
    """obs_align's initialisation: ``states`` (default) the rigid motion under which the demo's states look like the
    base's own episodes (:mod:`geoadapt.evidence`), ``rigid`` the rigid motion of lowest imitation loss
    (:mod:`geoadapt.adapters.rigid`), ``identity`` starts the optimiser from T = identity"""
    env_steps: int | None = None
    """env-step budget of an optimiser that steps the env (awr, ppo; None: the optimiser's default)"""
    iterations: int | None = None
    """optimiser iterations (None: the optimiser's default)"""
    optim: dict[str, float | int | str | bool] = {}
    """optimiser settings, validated by the optimiser's settings model"""
    adapter: dict[str, float | int | str | bool] = {}
    """the target class's own fields (``Adapter.fields_model``: obs_align's ``prior``, hard_switch's ``epsilon``, a
    plugin class's own), validated by that model; ``epsilon``, ``alpha``, ``prior`` and ``demo_noise`` may also be
    given flat, as aliases of this section"""
    env: dict[str, float | int] = {}
    """the task's parameters (``Task.params_model``; CarGoal: its physics, actuator, start distribution and time
    limit) for the demos, the training rollouts and the evaluation; absent keys keep the env's defaults"""
    eval_env: dict[str, float | int] = {}
    """parameters the evaluation alone changes, over ``env`` (generalisation to dynamics the demos never saw)"""
    eval_episodes: int = 100
    """evaluation episodes"""
    eval_every: int | None = None
    """also evaluate every N optimiser iterations during training (success over training, the paper's Fig. 3),
    reported as ``eval/success_rate`` and ``eval/switch_rate`` at that step; None: only at the end"""
    train_eval_episodes: int = 20
    """episodes of each evaluation during training"""
    base_policies: str | None = None
    """base-policy store directory (None: the shipped store)"""

    @pydantic.field_validator("target_class")
    @classmethod
    def _known_class(cls, v: str) -> str:
        if v not in ADAPTERS:
            raise ValueError(f"unknown target class {v!r} (known: {_known(target_classes())})")
        return v

    @pydantic.field_validator("optimiser")
    @classmethod
    def _known_optimiser(cls, v: str) -> str:
        if v not in OPTIMISERS:
            raise ValueError(f"unknown optimiser {v!r} (known: {_known(optimisers())})")
        return v

    @pydantic.model_validator(mode="before")
    @classmethod
    def _default_goal(cls, data: Any) -> Any:
        """An absent or empty goal is the task's default target (an unknown task is the task field's error)."""
        if isinstance(data, dict) and not data.get("goal"):
            try:
                data = {**data, "goal": get_task(data.get("task", DEFAULT_TASK), require=False).target_goal}
            except TaskError:
                pass
        return data

    @pydantic.field_validator("task")
    @classmethod
    def _known_task(cls, v: str) -> str:
        try:
            get_task(v)
        except TaskError as exc:
            raise ValueError(str(exc)) from None
        return v

    @pydantic.field_validator("goal")
    @classmethod
    def _task_goal(cls, v: tuple[float, ...], info: pydantic.ValidationInfo) -> tuple[float, ...]:
        if "task" not in info.data:
            return v  # the task is invalid: its own error says so
        return get_task(info.data["task"]).check_goal(v)

    @pydantic.field_validator("env", "eval_env")
    @classmethod
    def _task_params(cls, v: dict[str, Any], info: pydantic.ValidationInfo) -> dict[str, Any]:
        if "task" in info.data:
            get_task(info.data["task"]).env_kwargs(v, label=info.field_name)  # ValueError naming the parameter
        return v

    @pydantic.field_validator("demo_timesteps")
    @classmethod
    def _demos(cls, v: int) -> int:
        if v < 0:
            raise ValueError(f"demo_timesteps must be >= 0, got {v}")
        return v

    @pydantic.field_validator("demo_episodes")
    @classmethod
    def _episodes(cls, v: int | None) -> int | None:
        if v is not None and v < 1:
            raise ValueError(f"demo_episodes must be >= 1, got {v}")
        return v

    @pydantic.field_validator("demo_noise")
    @classmethod
    def _noise(cls, v: float | None) -> float | None:
        if v is not None and not (v >= 0.0 and math.isfinite(v)):
            raise ValueError(f"demo_noise must be a finite std >= 0, got {v}")
        return v

    @pydantic.field_validator("epsilon", "alpha")
    @classmethod
    def _unit(cls, v: float | None, info: pydantic.ValidationInfo) -> float | None:
        if v is not None and not (0.0 <= v <= 1.0):
            raise ValueError(f"{info.field_name} must be in [0, 1], got {v}")
        return v

    @pydantic.field_validator("env_steps")
    @classmethod
    def _env_steps(cls, v: int | None) -> int | None:
        if v is not None and v < 0:
            raise ValueError(f"env_steps must be >= 0, got {v}")
        return v

    @pydantic.field_validator("iterations", "eval_episodes", "eval_every", "train_eval_episodes")
    @classmethod
    def _positive(cls, v: int | None, info: pydantic.ValidationInfo) -> int | None:
        if v is not None and v < 1:
            raise ValueError(f"{info.field_name} must be >= 1, got {v}")
        return v

    @pydantic.field_serializer("adapter")
    def _section_beyond_the_flat(self, section: dict[str, Any]) -> dict[str, Any]:
        """Dumped, the section holds what the flat fields do not (a plugin class's own): each value once."""
        return {k: v for k, v in section.items() if k not in CLASS_FIELDS}

    @pydantic.model_validator(mode="before")
    @classmethod
    def _flat_aliases(cls, data: Any) -> Any:
        """The flat class fields and the ``adapter:`` section are one record: a flat field given goes into the
        section and a section's value of a flat field shows flat too (the same value either way)."""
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

    @pydantic.model_validator(mode="after")
    def _consistent(self) -> TrialConfig:
        own = self.adapter_class.fields_model.model_fields
        for name in self.adapter:
            if name in CLASS_FIELDS and name not in own:
                raise ValueError(f"{name} applies to {_owners(name)} only, not {self.target_class}")
            if name not in own:
                raise ValueError(f"adapter.{name} is not a field of {self.target_class} (its fields: "
                                 f"{', '.join(own) or 'none'})")
        try:
            self.class_fields()
        except pydantic.ValidationError as exc:
            err = exc.errors()[0]
            raise ValueError(f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']} ({self.target_class})") from None
        reason = pair_reason(self.target_class, self.optimiser)
        if reason is not None:
            raise ValueError(f"target_class {self.target_class} with optimiser {self.optimiser} does not apply: "
                             f"{reason}")
        self._state_evidence_applies()
        if self.demo_episodes is not None and "demo_timesteps" in self.model_fields_set:
            raise ValueError("give demo_episodes or demo_timesteps, not both")
        demos = self.demo_timesteps if self.demo_episodes is None else self.demo_episodes
        reason = self.optimiser_class.budget_reason(demos, self.env_steps)
        if reason is not None:
            raise ValueError(reason)
        try:
            self.optimiser_class.settings_model(**self.optim)
        except pydantic.ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(p) for p in err["loc"])
            known = ", ".join(self.optimiser_class.settings_model.model_fields)
            msg = f"unknown setting of {self.optimiser} (known: {known})" if err["type"] == "extra_forbidden" else \
                err["msg"]
            raise ValueError(f"optim.{where}: {msg}") from None
        return self

    def _state_evidence_applies(self) -> None:
        """A states prior or state selection needs a goal-reaching task (:func:`goal_reaching_reason`)."""
        task = self.task_spec
        reason = goal_reaching_reason(task, f"prior: states ({self.target_class}'s default)") if getattr(
            self.class_fields(), "prior", None) == "states" else None
        if reason is None and self.uses_state_selection:
            reason = goal_reaching_reason(task, "selection: states (the default)")
        if reason is not None:
            raise ValueError(reason)

    # -- what the trial uses, from the class's and the optimiser's own declarations ---------------------------
    @property
    def uses_state_selection(self) -> bool:
        """Members chosen by state evidence: ``selection: states`` for a class fitted once per base, with demos."""
        cls = self.adapter_class
        return self.selection == "states" and cls.uses_bases and not cls.multi_base and self.uses_demos

    @property
    def adapter_class(self) -> type[Adapter]:
        return ADAPTERS[self.target_class]

    @property
    def optimiser_class(self) -> type[Optimiser]:
        return OPTIMISERS[self.optimiser]

    @property
    def task_spec(self) -> Task:
        """The task object (:func:`geoadapt.tasks.get_task`)."""
        return get_task(self.task)

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """The task env's keyword arguments of the demos and the training rollouts (``env``)."""
        return self.task_spec.env_kwargs(self.env)

    @property
    def eval_kwargs(self) -> dict[str, Any]:
        """The evaluation env's: ``env`` with ``eval_env`` over it."""
        return self.task_spec.env_kwargs({**self.env, **self.eval_env}, label="eval_env")

    @property
    def store(self) -> str | Path | None:
        """The base-policy store: ``base_policies``, else the task's shipped one."""
        return self.base_policies or self.task_spec.store_path()

    def class_fields(self) -> ClassFields:
        """The target class's own fields: the ``adapter:`` section (and its flat aliases) validated by the class's
        model, its defaults where absent."""
        return self.adapter_class.fields_model(**self.adapter)

    @property
    def demo_steps(self) -> int:
        """The demo timesteps the trial asks for (0 for an optimiser that learns from no demos; with
        ``demo_episodes``, the episodes' timesteps are known once they are built: ``len(demos)``)."""
        if self.demo_episodes is not None:
            return 0 if self.optimiser_class.demo_timesteps_used(1) == 0 else -1
        return self.optimiser_class.demo_timesteps_used(self.demo_timesteps)

    @property
    def uses_demos(self) -> bool:
        return self.demo_steps != 0

    @property
    def effective_demo_noise(self) -> float:
        """The demonstrator's noise std the demos are built with (0 when there are no demos)."""
        return float(self.class_fields().demo_noise) if self.uses_demos else 0.0

    def resolved(self) -> dict[str, Any]:
        """The config as JSON values with what was used filled in (what a sweep records as MLflow params): the
        class's own fields with its defaults where they were None. A field the class does not have stays None,
        and so does ``demo_noise`` when there are no demos (the optimiser learns from none, or demo_timesteps 0)."""
        out = self.model_dump(mode="json")
        used = self.class_fields().model_dump(mode="json")
        for name in CLASS_FIELDS:
            if name in used and not (name == "demo_noise" and not self.uses_demos):
                out[name] = used[name]
        # a class's fields beyond the flat ones (a plugin's own), each a param of its own, as optim's are
        out.pop("adapter")
        out.update({f"adapter.{k}": v for k, v in used.items() if k not in CLASS_FIELDS})
        if self.demo_episodes is not None:  # the episodes' timesteps are the run's data/demo_timesteps
            out["demo_timesteps"] = None
        return out

    def defaulted(self) -> list[str]:
        """The fields :meth:`resolved` filled in from the class's defaults (None in this config)."""
        filled = self.resolved()
        flat = [n for n in CLASS_FIELDS if getattr(self, n) is None and filled[n] is not None]
        return flat + [f"adapter.{k}" for k in self.adapter_class.fields_model.model_fields
                       if k not in CLASS_FIELDS and k not in self.adapter]

