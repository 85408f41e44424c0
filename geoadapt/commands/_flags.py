"""Flags generated from a pydantic model's field declarations: each field's type gives the flag's parsing and
choices, its default the flag's, its docstring the flag's help (the model's ``use_attribute_docstrings``).

A field's check (an ``AfterValidator`` in its type, :mod:`geoadapt.trial_fields`) has the argument type that
applies it to a flag's text (:data:`ARG_TYPES`), so that a bad value is argparse's one line naming the flag.
"""

from __future__ import annotations

import argparse
import re
import types
import typing
from collections.abc import Collection, Mapping, Sequence
from typing import Annotated, Any, Literal

import pydantic
from pydantic.fields import FieldInfo

from geoadapt import trial_fields as checks
from geoadapt.commands._args import (
    GOAL_METAVAR,
    TaskParam,
    goal_arg,
    noise_std,
    non_negative_int,
    positive_int,
    setting,
    unit_float,
)

#: A field's check -> the argument type that applies it to a flag's text.
ARG_TYPES = {checks.non_negative: non_negative_int, checks.positive: positive_int, checks.unit_interval: unit_float,
             checks.noise_std: noise_std}

_ROLE = re.compile(r":\w+:`~?([^`]+)`")


def field_help(info: FieldInfo) -> str:
    """A field's docstring as one line of plain text (roles and literals unmarked, ``%`` escaped for argparse)."""
    text = _ROLE.sub(r"\1", info.description or "").replace("``", "")
    return " ".join(text.split()).replace("%", "%%")


def _unwrapped(annotation: Any) -> tuple[Any, list[Any]]:
    """``annotation`` without ``| None`` and ``Annotated``, and the checks ``Annotated`` named."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        annotation = next(a for a in typing.get_args(annotation) if a is not type(None))
    if typing.get_origin(annotation) is Annotated:
        annotation, *meta = typing.get_args(annotation)
        return annotation, [m.func for m in meta if isinstance(m, pydantic.AfterValidator)]
    return annotation, []


def flag_arguments(info: FieldInfo, metavar: str | None = None) -> dict[str, Any]:
    """``add_argument``'s keyword arguments for a field (``metavar``: the flag's, where its type says none better);
    a ``TypeError`` for a type no flag parses."""
    annotation, named = _unwrapped(info.annotation)
    named += [m.func for m in info.metadata if isinstance(m, pydantic.AfterValidator)]
    kwargs: dict[str, Any] = {"help": field_help(info)}
    if annotation is bool:
        kwargs["action"] = "store_true"
    elif typing.get_origin(annotation) is Literal:
        kwargs["choices"] = typing.get_args(annotation)
    elif typing.get_origin(annotation) is dict:
        action = TaskParam if checks.task_params in named else "append"  # a task's parameters are numbers
        kwargs.update(type=setting, action=action, metavar="KEY=VALUE", help=f"{kwargs['help']} (repeatable)")
    elif typing.get_origin(annotation) is tuple:
        kwargs.update(type=goal_arg, metavar=GOAL_METAVAR)
    elif annotation in (int, float, str):
        arg_types = [ARG_TYPES[c] for c in named if c in ARG_TYPES]
        kwargs.update(type=arg_types[0] if arg_types else annotation,
                      metavar=metavar or ("N" if annotation is int else "X" if annotation is float else "NAME"))
    else:
        raise TypeError(f"no flag parses a field of type {annotation!r}")
    if metavar is not None and "metavar" in kwargs:
        kwargs["metavar"] = metavar
    return kwargs


def add_field_flags(p: argparse.ArgumentParser, model: type[pydantic.BaseModel], names: Sequence[str], *,
                    metavars: Mapping[str, str] | None = None, unset: Collection[str] = ()) -> None:
    """A flag ``--field-name`` per field of ``model`` in ``names``, in that order: required where the field is,
    else with the field's default (``unset``: None, the field given only when the flag is)."""
    for name in names:
        info = model.model_fields[name]
        kwargs = flag_arguments(info, (metavars or {}).get(name))
        if info.is_required():
            kwargs["required"] = True
        elif kwargs.get("action") in ("append", TaskParam):
            kwargs["default"] = []
        else:
            kwargs["default"] = None if name in unset else info.get_default(call_default_factory=True)
        p.add_argument(f"--{name.replace('_', '-')}", **kwargs)
