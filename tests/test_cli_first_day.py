"""What a first day on the command line meets: ``--help`` shows each option's default on every subcommand (and
never a default that says nothing), the commands are listed in workflow order, a missing MLflow store is said
before MLflow (or torch) is imported, and ``pip install 'geoadapt[cluster]'`` brings what ``sweep submit``
needs."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from geoadapt.cli import build_parser

pytestmark = pytest.mark.exact

ROOT = Path(__file__).resolve().parent.parent


def _parsers(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()):
    yield prefix, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*prefix, name))


def test_every_subcommands_help_shows_the_defaults_that_say_something():
    shown = 0
    for prefix, parser in _parsers(build_parser()):
        text = " ".join(parser.format_help().split())  # one line: a default may wrap
        for bad in ("(default: None)", "(default: False)", "(default: True)", "(default: [])"):
            assert bad not in text, (prefix, bad)
        for action in parser._actions:
            default = action.default
            if not action.option_strings or default in (None, argparse.SUPPRESS, [], ()) or isinstance(default, bool):
                continue
            entry = " ".join(parser._get_formatter()._format_action(action).split())
            assert "default" in entry.lower(), (prefix, entry)  # its help names its default
            assert len(re.findall(r"\bdefault\b", entry)) == 1 or "(default:" not in entry, entry  # once
            shown += 1
    assert shown > 40
    adapt = " ".join(next(p for k, p in _parsers(build_parser()) if k == ("adapt",)).format_help().split())
    assert "--seed S seed of the demos, the adapter's init and the optimiser (default: 0)" in adapt
    assert "--eval-episodes N evaluation episodes (default: 100)" in adapt  # a generated flag reads as written
    rollout = " ".join(next(p for k, p in _parsers(build_parser()) if k == ("rollout",)).format_help().split())
    assert "--episodes N default: 100" in rollout  # an option without help still shows its default
    best = " ".join(next(p for k, p in _parsers(build_parser()) if k == ("sweep", "best")).format_help().split())
    assert "--top K how many configs (default 1) --out" in best  # a help that names its default keeps its words


def test_the_commands_are_listed_in_workflow_order():
    text = build_parser().format_help()
    order = ["check-task", "pretrain", "store", "evaluate", "demos", "adapt", "rollout", "export", "sweep", "report",
             "ui", "bench"]
    found = [m.group(1) for m in re.finditer(r"^    ([\w-]+)\s", text, re.MULTILINE)]
    assert found == order


# Runs the CLI in a fresh interpreter from an empty directory, then prints whether MLflow or torch was imported.
_PROBE = """\
import json, sys
from geoadapt.cli import main
code = main(sys.argv[1:])
print(json.dumps({"code": code, "imported": sorted(m for m in ("mlflow", "torch") if m in sys.modules)}))
"""


@pytest.mark.parametrize(("args", "said"), [
    (["report", "--experiment", "nosuch"], "geoadapt report: error: tracking uri sqlite:///{cwd}/mlflow.db: no "
                                           "MLflow store at {cwd}/mlflow.db (nothing is tracked there)"),
    (["ui"], "geoadapt ui: error: tracking uri sqlite:///{cwd}/mlflow.db: no MLflow store at {cwd}/mlflow.db"),
    (["rollout", "--run-id", "abc123"], "geoadapt rollout: error: tracking uri sqlite:///{cwd}/mlflow.db: no MLflow "
                                        "store at {cwd}/mlflow.db"),
    (["rollout", "--run-id", "abc", "--tracking-uri", "file:{cwd}/runs"], "geoadapt rollout: error: --tracking-uri "
                                                                          "file:{cwd}/runs: no MLflow store at "),
    (["ui", "--tracking-uri", "sqlite:///{cwd}/other.db"], "geoadapt ui: error: --tracking-uri sqlite:///{cwd}/other.db"),
    (["rollout", "--artifacts", "nosuch"], "geoadapt rollout: error: --artifacts nosuch: no such artifacts directory"),
])
def test_a_missing_store_is_said_before_mlflow_or_torch_is_imported(args, said, tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    cwd = tmp_path.resolve()
    proc = subprocess.run([sys.executable, "-c", _PROBE, *(a.format(cwd=cwd) for a in args)], cwd=cwd,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    probe = json.loads(proc.stdout.strip().splitlines()[-1])
    assert probe == {"code": 2, "imported": []}, (probe, proc.stderr)
    assert proc.stderr.strip().startswith(said.format(cwd=cwd)) and len(proc.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []  # nothing made, no empty store


def test_the_cluster_extra_brings_the_jobs_api():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    ray_bound = next(d for d in project["dependencies"] if d.startswith("ray["))[len("ray[tune]"):]
    assert extras["cluster"] == [f"ray[default]{ray_bound}"]  # the same ray, with the dashboard's jobs API
    assert set(extras["cluster"]) <= set(extras["test"])  # the tests that submit have it too
    from ray.job_submission import JobSubmissionClient  # installed here by that requirement

    assert JobSubmissionClient is not None
