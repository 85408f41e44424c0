"""A target class written here alone, with a field of its own: the trial's ``adapter:`` section validates it with
the class's model, a trial runs with it, and a sweep spec plans over it (``adapter.gain``)."""

from __future__ import annotations

from pathlib import Path

import pydantic
import pytest
import torch

from geoadapt import adapters
from geoadapt.adapters import ClassFields, SingleBaseAdapter
from geoadapt.policies.mlp import GaussianMLPPolicy
from geoadapt.sweep.spec.load import load_spec
from geoadapt.sweep.spec.plan import plan_trials
from geoadapt.trial import TrialConfig, run_trial

pytestmark = pytest.mark.smoke


class ScaledFields(ClassFields):
    """The class's own field: how strongly the base's action is scaled."""

    gain: float = pydantic.Field(1.0, gt=0.0, le=10.0)
    """the factor on the base's mean action"""


class Scaled(SingleBaseAdapter):
    """Mean ``gain * mu_base(s) + b``: ``gain`` a trial field, ``b`` trained."""

    name = "scaled_test"
    fields_model = ScaledFields

    @classmethod
    def build(cls, bases, base_index, fields, generator):
        assert isinstance(fields, ScaledFields)
        return cls(bases[0 if base_index is None else base_index], fields.gain)

    def __init__(self, base: GaussianMLPPolicy, gain: float) -> None:
        super().__init__(base)
        self.gain = gain
        self.b = torch.nn.Parameter(torch.zeros(base.config.act_dim))

    def mean_log_std(self, obs):
        return self.gain * self.base(obs) + self.b, self.base.log_std


@pytest.fixture
def scaled():
    adapters.register(Scaled)
    yield Scaled
    adapters.ADAPTERS.pop(Scaled.name, None)


def test_the_class_field_is_validated_by_the_class_model(scaled):
    config = TrialConfig(target_class="scaled_test", optimiser="sgd", adapter={"gain": 0.5})
    assert config.class_fields().gain == 0.5
    assert config.resolved()["adapter.gain"] == 0.5
    assert TrialConfig(target_class="scaled_test", optimiser="sgd").defaulted() == ["demo_noise", "adapter.gain"]
    with pytest.raises(pydantic.ValidationError, match="gain"):
        TrialConfig(target_class="scaled_test", optimiser="sgd", adapter={"gain": -1})
    with pytest.raises(pydantic.ValidationError, match="adapter.gian is not a field of scaled_test"):
        TrialConfig(target_class="scaled_test", optimiser="sgd", adapter={"gian": 2})
    with pytest.raises(pydantic.ValidationError, match="gain"):  # another class has no such field
        TrialConfig(target_class="obs_align", optimiser="sgd", adapter={"gain": 2})


def test_a_trial_runs_with_the_field(scaled, tmp_path):
    result = run_trial({"target_class": "scaled_test", "optimiser": "sgd", "adapter": {"gain": 0.5},
                        "demo_timesteps": 200, "iterations": 2, "eval_episodes": 2}, cache_dir=tmp_path)
    assert result.info["chosen_base"] is not None and result.metrics["eval/episodes"] == 2


def test_a_sweep_dry_run_plans_over_the_field(scaled, tmp_path: Path):
    spec = tmp_path / "scaled.yaml"
    spec.write_text("name: scaled\nfixed: {target_class: scaled_test, optimiser: sgd, demo_timesteps: 200}\n"
                    "space:\n  adapter.gain: {grid: [0.5, 2.0]}\nsearch: {algorithm: grid}\n")
    entries = plan_trials(load_spec(spec).spec).trials
    assert [e.params["adapter.gain"] for e in entries] == [0.5, 2.0]


def test_the_flat_fields_are_aliases_of_the_section():
    flat = TrialConfig(target_class="hard_switch", optimiser="sgd", epsilon=0.2)
    section = TrialConfig(target_class="hard_switch", optimiser="sgd", adapter={"epsilon": 0.2})
    assert flat == section and flat.epsilon == section.epsilon == 0.2
    with pytest.raises(pydantic.ValidationError, match="give one"):
        TrialConfig(target_class="hard_switch", optimiser="sgd", epsilon=0.2, adapter={"epsilon": 0.3})
