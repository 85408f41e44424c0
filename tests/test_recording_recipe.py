"""docs/bring_your_own.md's recipe "A Minari recording in", run as written: its Python block records three drives and
saves them with Minari's ``create_dataset_from_buffers``; its ``geoadapt adapt`` line learns from the first; its
sweep spec plans the recording's first 1, 2 and 3 episodes, and each planned trial runs (at a tiny budget)."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest
import yaml
from adapt_fixtures import one_thread  # noqa: F401 (autouse fixture)
from recordings import PERSON_GOAL, person_episode

pytestmark = pytest.mark.smoke

DOC = Path(__file__).resolve().parent.parent / "docs" / "bring_your_own.md"
SECTION = "## A Minari recording in"


def blocks(kind: str) -> list[str]:
    """The section's fenced blocks of one kind (``python``, ``bash``, ``yaml``)."""
    text = DOC.read_text(encoding="utf-8")
    section = text[text.index(SECTION):]
    end = section.find("\n## ", 1)
    section = section if end < 0 else section[:end]
    return re.findall(rf"^```{kind}\n(.*?)^```", section, re.S | re.M)


def test_the_recipe_runs_as_written(tmp_path, monkeypatch, cli_in_process):
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    (python,) = blocks("python")
    exec(compile(python, str(DOC), "exec"), {"__name__": "recipe"})  # noqa: S102 (the doc's own code)
    dataset = minari.load_dataset("cargoal/my-drive-v0")
    assert dataset.total_episodes == 3
    first = next(dataset.iterate_episodes())
    same = person_episode(PERSON_GOAL, 0)  # the driver of tests/test_recorded_driver.py, measured in the doc
    np.testing.assert_array_equal(first.actions, same["actions"])
    assert first.terminations[-1]

    (bash,) = blocks("bash")
    (line,) = [ln for ln in bash.splitlines() if ln.startswith("geoadapt adapt")]
    proc = cli_in_process(shlex.split(line)[1:])
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["demo_source"] == "minari:cargoal/my-drive-v0" and doc["data/demo_episodes"] == 1
    assert doc["data/demo_timesteps"] == len(same["actions"]) and doc["eval/success_rate"] >= 0.0

    (spec_text,) = blocks("yaml")
    spec = tmp_path / "study.yaml"
    spec.write_text(spec_text)
    from geoadapt.sweep.spec import load_spec
    from geoadapt.trial import run_trial

    entries = load_spec(spec).plan.trials
    assert sorted({e.config["demo_episodes"] for e in entries}) == [1, 2, 3] and len(entries) == 9
    for size in (1, 2, 3):
        entry = next(e for e in entries if e.config["demo_episodes"] == size)
        metrics = run_trial({**entry.config, "iterations": 2, "eval_episodes": 2}).metrics
        assert metrics["data/demo_episodes"] == size
    assert yaml.safe_load(spec_text)["fixed"]["demo_source"] == "minari:cargoal/my-drive-v0"
