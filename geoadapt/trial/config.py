"""The trial's configuration: :class:`TrialConfig`, every field validated, an error naming the field.

The fields, their docstrings and the checks that need no registry are declared in
:class:`geoadapt.trial_fields.TrialFields`; this module adds the checks against the registries and what the trial
uses of the config. What a trial does with a target class and an optimiser it asks them (their traits and their
own fields, declared in their own files; the registries :data:`geoadapt.adapters.ADAPTERS` and
:data:`geoadapt.optim.OPTIMISERS` are the only lists of names).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pydantic

from geoadapt.adapters import ADAPTERS, Adapter, ClassFields
from geoadapt.evidence import goal_reaching_reason
from geoadapt.optim import OPTIMISERS
from geoadapt.optim.base import Optimiser
from geoadapt.tasks import Task, get_task
from geoadapt.trial_fields import CLASS_FIELDS, TrialFields

__all__ = ["CLASS_FIELDS", "TrialConfig", "check_consistent", "optimisers", "pair_reason", "target_classes"]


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


def _first_error(exc: pydantic.ValidationError) -> tuple[str, dict[str, Any]]:
    """The first error of ``exc``: its dotted location and the error."""
    err = exc.errors()[0]
    return ".".join(str(p) for p in err["loc"]), err


def check_class_fields(config: TrialConfig) -> None:
    """The ``adapter:`` section (and its flat aliases) holds fields of the target class, valid by its model."""
    own = config.adapter_class.fields_model.model_fields
    for name in config.adapter:
        if name in CLASS_FIELDS and name not in own:
            raise ValueError(f"{name} applies to {_owners(name)} only, not {config.target_class}")
        if name not in own:
            raise ValueError(f"adapter.{name} is not a field of {config.target_class} (its fields: "
                             f"{', '.join(own) or 'none'})")
    try:
        config.class_fields()
    except pydantic.ValidationError as exc:
        where, err = _first_error(exc)
        raise ValueError(f"{where}: {err['msg']} ({config.target_class})") from None


def check_state_evidence(config: TrialConfig) -> None:
    """A states prior or state selection needs a goal-reaching task (:func:`goal_reaching_reason`)."""
    task = config.task_spec
    reason = goal_reaching_reason(task, f"prior: states ({config.target_class}'s default)") if getattr(
        config.class_fields(), "prior", None) == "states" else None
    if reason is None and config.uses_state_selection:
        reason = goal_reaching_reason(task, "selection: states (the default)")
    if reason is not None:
        raise ValueError(reason)


def check_demos_and_budget(config: TrialConfig) -> None:
    """One demo size (episodes or timesteps), within what the optimiser's budget allows."""
    if config.demo_episodes is not None and "demo_timesteps" in config.model_fields_set:
        raise ValueError("give demo_episodes or demo_timesteps, not both")
    demos = config.demo_timesteps if config.demo_episodes is None else config.demo_episodes
    reason = config.optimiser_class.budget_reason(demos, config.env_steps)
    if reason is not None:
        raise ValueError(reason)
    if config.demo_source is not None and not config.uses_demos:
        raise ValueError(f"demo_source: optimiser {config.optimiser} learns from no demos")
    if config.clip_actions and config.demo_source is None:
        raise ValueError("clip_actions applies to a recording (demo_source): the expert's actions lie in the box")
    if config.demo_source is not None and config.demo_noise is not None:
        raise ValueError("demo_noise is the expert's DART noise: a recording (demo_source) is not made by the expert")


def check_optim_settings(config: TrialConfig) -> None:
    """``optim:`` holds settings of the optimiser, valid by its settings model."""
    settings_model = config.optimiser_class.settings_model
    try:
        settings_model(**config.optim)
    except pydantic.ValidationError as exc:
        where, err = _first_error(exc)
        known = ", ".join(settings_model.model_fields)
        msg = f"unknown setting of {config.optimiser} (known: {known})" if err["type"] == "extra_forbidden" else \
            err["msg"]
        raise ValueError(f"optim.{where}: {msg}") from None


def check_consistent(config: TrialConfig) -> None:
    """The checks across fields, in this order: the class's fields, the pair, state evidence, the demos and the
    budget, the optimiser's settings (a ``ValueError`` naming what is wrong)."""
    check_class_fields(config)
    reason = pair_reason(config.target_class, config.optimiser)
    if reason is not None:
        raise ValueError(f"target_class {config.target_class} with optimiser {config.optimiser} does not apply: "
                         f"{reason}")
    check_state_evidence(config)
    check_demos_and_budget(config)
    check_optim_settings(config)


def resolved_params(config: TrialConfig) -> dict[str, Any]:
    """:meth:`TrialConfig.resolved`."""
    out = config.model_dump(mode="json")
    used = config.class_fields().model_dump(mode="json")
    for name in CLASS_FIELDS:
        if name in used and not (name == "demo_noise" and not config.uses_expert_demos):
            out[name] = used[name]
    # a class's fields beyond the flat ones (a plugin's own), each a param of its own, as optim's are
    out.pop("adapter")
    out.update({f"adapter.{k}": v for k, v in used.items() if k not in CLASS_FIELDS})
    if config.demo_episodes is not None:  # the episodes' timesteps are the run's data/demo_timesteps
        out["demo_timesteps"] = None
    return out


def defaulted_fields(config: TrialConfig) -> list[str]:
    """:meth:`TrialConfig.defaulted`."""
    filled = config.resolved()
    flat = [n for n in CLASS_FIELDS if getattr(config, n) is None and filled[n] is not None]
    return flat + [f"adapter.{k}" for k in config.adapter_class.fields_model.model_fields
                   if k not in CLASS_FIELDS and k not in config.adapter]


class TrialConfig(TrialFields):
    """One trial. Every field is validated; an error names the field and the reason (the fields:
    :class:`~geoadapt.trial_fields.TrialFields`)."""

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

    @pydantic.model_validator(mode="after")
    def _consistent(self) -> TrialConfig:
        check_consistent(self)
        return self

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
    def uses_expert_demos(self) -> bool:
        """Demos made by the task's expert (not a recording: ``demo_source``)."""
        return self.uses_demos and self.demo_source is None

    @property
    def effective_demo_noise(self) -> float:
        """The demonstrator's noise std the demos are built with (0 when there are no demos, or a recording)."""
        return float(self.class_fields().demo_noise) if self.uses_expert_demos else 0.0

    def resolved(self) -> dict[str, Any]:
        """The config as JSON values with what was used filled in (what a sweep records as MLflow params): the
        class's own fields with its defaults where they were None. A field the class does not have stays None,
        and so does ``demo_noise`` when there are no expert demos (the optimiser learns from none, demo_timesteps 0,
        or a recording: ``demo_source``)."""
        return resolved_params(self)

    def defaulted(self) -> list[str]:
        """The fields :meth:`resolved` filled in from the class's defaults (None in this config)."""
        return defaulted_fields(self)
