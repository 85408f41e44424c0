"""A trial actor comes up without the training stack when its trials need none (geoadapt.sweep.run.trainable):
the trainable's module and a pickled plan load without torch, and a no-op trial runs on the entry's validated
config, scoring as the driver computes it."""

from __future__ import annotations

import pickle
import subprocess
import sys

import pytest

from geoadapt.sweep.run.trainable import SweepContext, noop_score
from geoadapt.sweep.spec.space import make_entry
from geoadapt.trial import TrialConfig

pytestmark = pytest.mark.exact

ACTOR = """
import pickle, sys
import geoadapt.sweep.run.trainable as trainable
ctx = pickle.loads(sys.stdin.buffer.read())
function = trainable.TRIAL_FUNCTIONS[ctx.trial_fn]
entry = ctx.planned[0]
result = function.run({**entry.params, "seed": 3}, report=lambda m, s: None)
print(repr(result.metrics["eval/success_rate"]), "torch" in sys.modules, "geoadapt.trial" in sys.modules)
"""


def test_a_no_op_trial_actor_never_loads_torch():
    config = {"target_class": "hard_switch", "optimiser": "cem", "iterations": 2}
    ctx = SweepContext(sweep_dir="unused", store=None, rollout_workers=(), planned=(make_entry(config, "t0"),),
                       trial_fn="noop")
    out = subprocess.run([sys.executable, "-c", ACTOR], input=pickle.dumps(ctx), capture_output=True, check=True)
    score, torch_loaded, trial_loaded = out.stdout.decode().split()
    assert (torch_loaded, trial_loaded) == ("False", "False")
    expected = noop_score(TrialConfig.model_validate({**config, "seed": 3}).resolved())
    assert float(score) == expected
    # a spec that spells out every default (sweep best) is the same trial, with the same score
    spelled = TrialConfig.model_validate(config).resolved()
    assert noop_score(make_entry(spelled, "t0").params | {"seed": 3}) == expected
