"""docs/bring_your_own.md's recipe "SB3 policies in", run as written: its Python blocks (train with SB3, the three
lines that turn a VecNormalize into an npz), its spec, and its commands, in a fresh directory."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest

pytestmark = pytest.mark.smoke
pytest.importorskip("stable_baselines3")

DOC = Path(__file__).resolve().parent.parent / "docs" / "bring_your_own.md"
BLOCK = re.compile(r"^```(\w+)\n(.*?)^```$", re.S | re.M)


def section(title: str) -> str:
    text = DOC.read_text(encoding="utf-8")
    start = text.index(f"\n## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start:end if end >= 0 else None]


def test_the_sb3_recipe_runs_as_written(tmp_path, monkeypatch, cli_in_process):
    blocks = BLOCK.findall(section("SB3 policies in"))
    assert [kind for kind, _ in blocks] == ["python", "python", "yaml", "bash"]
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for _kind, code in blocks[:2]:
        exec(compile(code, str(DOC), "exec"), namespace)  # noqa: S102 (the doc's own code, run as a reader would)
    assert (tmp_path / "ppo_30_0.zip").is_file() and (tmp_path / "norm_30_0.npz").is_file()
    (tmp_path / "import.yaml").write_text(blocks[2][1])
    outputs = []
    for line in blocks[3][1].strip().splitlines():
        args = shlex.split(line)
        assert args[0] == "geoadapt"
        r = cli_in_process(args[1:])
        assert r.returncode == 0, r.stderr
        outputs.append(json.loads(r.stdout))
    imported, evaluated = outputs
    assert [p["name"] for p in imported["policies"]] == ["goal_30_0"] == [p["name"] for p in evaluated["policies"]]
    manifest = json.loads((tmp_path / "my_bases" / "manifest.json").read_text())["policies"][0]
    assert manifest["source"]["normalisation"]["file"] == "norm_30_0.npz"
    assert manifest["source"]["algorithm"] == "PPO" and manifest["policy"]["normalise"] is True
