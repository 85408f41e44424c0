"""``geoadapt adapt``'s flags are generated from the trial's field declarations (geoadapt.trial_fields): each
flag's help is its field's docstring, its default the field's, its choices the field's, and a bad value is
refused by the same check the field applies to a spec."""

from __future__ import annotations

import argparse
import subprocess
import sys
import typing

import pydantic
import pytest

from geoadapt.commands import adapt
from geoadapt.commands._flags import add_field_flags, field_help
from geoadapt.stats import best_by_mode, best_first, better
from geoadapt.trial_fields import TrialFields

pytestmark = pytest.mark.exact


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="adapt", exit_on_error=False)
    adapt.add_arguments(p)
    return p


def _actions() -> dict[str, argparse.Action]:
    return {a.dest: a for a in _parser()._actions}


def test_every_flag_field_is_a_flag_with_its_docstring_as_help() -> None:
    actions = _actions()
    for name in adapt.FLAG_FIELDS:
        help_text = field_help(TrialFields.model_fields[name])
        assert help_text, name  # every flag field has a docstring
        assert actions[name].help.startswith(help_text), name
        assert actions[name].option_strings == [f"--{name.replace('_', '-')}"]


def test_defaults_and_choices_are_the_fields() -> None:
    args = _parser().parse_args(["--target-class", "obs_align", "--optimiser", "cem"])
    for name in adapt.FLAG_FIELDS:
        info = TrialFields.model_fields[name]
        if info.is_required():
            continue
        want = None if name in ("goal", "demo_timesteps") else info.default
        assert getattr(args, name) == (list(want) if isinstance(want, dict) else want), name
    actions = _actions()
    assert actions["selection"].choices == typing.get_args(TrialFields.model_fields["selection"].annotation)
    assert actions["selection"].choices == ("states", "train", "held_out", "cross_val")
    assert actions["prior"].choices == ("states", "rigid", "identity")
    assert actions["target_class"].required and actions["optimiser"].required


@pytest.mark.parametrize("flag, value, field, message", [
    ("--seed", "-1", "seed", "expected a non-negative integer, got -1"),
    ("--demo-timesteps", "-1", "demo_timesteps", "expected a non-negative integer, got -1"),
    ("--demo-episodes", "0", "demo_episodes", "expected a positive integer, got 0"),
    ("--iterations", "0", "iterations", "expected a positive integer, got 0"),
    ("--epsilon", "1.5", "epsilon", "expected a number in [0, 1], got 1.5"),
    ("--demo-noise", "-0.1", "demo_noise", "expected a finite noise std >= 0, got -0.1"),
])
def test_a_flag_and_its_field_refuse_the_same_value(flag, value, field, message) -> None:
    with pytest.raises(argparse.ArgumentError, match=message.replace("[", r"\[").replace("]", r"\]")):
        _parser().parse_args(["--target-class", "obs_align", "--optimiser", "cem", flag, value])
    number = float(value) if "." in value else int(value)
    with pytest.raises(pydantic.ValidationError, match=f"{field} must be"):
        TrialFields(target_class="obs_align", optimiser="cem", **{field: number})


def test_a_field_type_no_flag_parses_is_a_type_error() -> None:
    class Odd(pydantic.BaseModel, use_attribute_docstrings=True):
        when: list[int] = []
        """a list"""

    with pytest.raises(TypeError, match="no flag parses a field of type"):
        add_field_flags(argparse.ArgumentParser(), Odd, ["when"])


def test_building_the_command_line_imports_no_torch() -> None:
    code = "import sys, geoadapt.cli as c; c.build_parser(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_best_by_mode_skips_nan_and_keeps_the_first_of_equal_ones() -> None:
    rows = [("a", float("nan")), ("b", 0.5), ("c", 0.9), ("d", 0.9), ("e", None), ("f", float("inf"))]
    assert best_by_mode(rows, lambda r: r[1], "max")[0] == "f"
    assert best_by_mode(rows, lambda r: r[1], "max", filter_nan_and_inf=True)[0] == "c"
    assert best_by_mode(rows, lambda r: r[1], "min")[0] == "b"
    assert best_by_mode(rows[:1], lambda r: r[1], "max") is None
    assert better(1.0, None, "min") and better(0.1, 0.2, "min") and not better(0.2, 0.2, "max")
    assert sorted([0.2, 0.9, 0.5], key=lambda v: best_first(v, "max")) == [0.9, 0.5, 0.2]
    assert sorted([0.2, 0.9, 0.5], key=lambda v: best_first(v, "min")) == [0.2, 0.5, 0.9]
