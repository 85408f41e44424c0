"""The documentation holds together: the README stays a user's door (at most 300 lines, its two commands named, no
stale path), and every relative link and image in README.md and docs/**/*.md resolves to an existing file, and its
#anchor to a heading of the target (GitHub's slug rule)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.exact

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.S | re.M)
CODE_SPAN = re.compile(r"(`+)(.+?)\1", re.S)
LINK = re.compile(r"\]\(\s*<?([^)\s>]+)>?(?:\s+[\"'][^)]*)?\)")  # [text](target), ![alt](target), nested too
HEADING = re.compile(r"^ {0,3}(#{1,6})\s+(.+?)\s*#*\s*$", re.M)
SCHEME = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")


def markdown_files() -> list[Path]:
    return [README, *sorted((ROOT / "docs").rglob("*.md"))]


def prose(text: str) -> str:
    """The text outside fenced code blocks and code spans (a link written as code is no link)."""
    return CODE_SPAN.sub("", FENCE.sub("", text))


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: the rendered text (code marks, link targets and emphasis dropped), lower case,
    every character but letters, digits, ``_``, ``-`` and spaces removed, spaces turned to ``-``."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)
    text = re.sub(r"[`*]", "", text)
    text = re.sub(r"[^\w\- ]", "", text.strip().lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every heading's anchor in ``path``; a repeated heading gets ``-1``, ``-2``, ... as on GitHub."""
    seen: dict[str, int] = {}
    out = set()
    for match in HEADING.finditer(FENCE.sub("", path.read_text(encoding="utf-8"))):
        base = slug(match.group(2))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def broken_links(path: Path) -> list[str]:
    """Each relative link of ``path`` that does not resolve, as ``file: target (why)``."""
    out = []
    for target in LINK.findall(prose(path.read_text(encoding="utf-8"))):
        if SCHEME.match(target):
            continue  # http(s), mailto: not checked here
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        where = f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}: {target}"
        if not dest.is_file():
            out.append(f"{where} (no such file)")
        elif anchor and (dest.suffix != ".md" or anchor not in anchors(dest)):
            out.append(f"{where} (no heading with that anchor)")
    return out


def test_the_readme_is_at_most_300_lines_and_names_its_two_commands():
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 300
    for command in ("make quickstart", "make test", "make test-fast"):
        assert f"`{command}`" in text or f"\n{command} " in text, command
    assert "docs/reproducibility.md" in text and "pytest -m golden" in text


def test_the_readmes_quickstart_spec_and_trial_count_are_the_shipped_ones():
    from geoadapt.sweep.spec import parse_spec, plan_trials

    text = README.read_text(encoding="utf-8")
    shipped = (ROOT / "geoadapt" / "sweeps" / "quickstart.yaml").read_text(encoding="utf-8")
    block = re.search(r"^```yaml\n(.*?)^```", text, re.S | re.M).group(1)
    assert block.splitlines() == [line for line in shipped.splitlines() if not line.startswith("#")]
    trials = len(plan_trials(parse_spec(shipped).spec).trials)
    assert f"({trials} trials)" in text and trials == 26


def test_paths_the_readme_names_exist():
    text = FENCE.sub("", README.read_text(encoding="utf-8"))
    named = {m.group(2) for m in CODE_SPAN.finditer(text)
             if re.fullmatch(r"(geoadapt|tests|docs|scripts|services|sweeps)/[\w./-]*", m.group(2))}
    assert {"sweeps/quickstart.yaml", "geoadapt/envs/"} <= named  # the pattern finds what it should
    assert [p for p in sorted(named) if not (ROOT / p).exists()] == []


@pytest.mark.parametrize("path", markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(path):
    assert broken_links(path) == []


def test_the_readme_and_docs_link_out_to_each_other():
    text = prose(README.read_text(encoding="utf-8"))
    for doc in ("docs/extending.md", "docs/deployment.md", "docs/reproducibility.md", "docs/results/findings.md",
                "docs/benchmarks.md"):
        assert f"]({doc}" in text, doc
    assert len(markdown_files()) > 10


@pytest.mark.parametrize("heading, anchor", [
    ("Comparing trials in MLflow", "comparing-trials-in-mlflow"),
    ("The paper's claims", "the-papers-claims"),
    ("One or two demonstrations: `selection`", "one-or-two-demonstrations-selection"),
    ("Fig. 1, the paper's comparison", "fig-1-the-papers-comparison"),
    ("Sweeps: specs, the cluster, MLflow and the report", "sweeps-specs-the-cluster-mlflow-and-the-report"),
    ("snake_case and ε — α", "snake_case-and-ε--α"),
])
def test_slugs_follow_githubs_rule(heading, anchor):
    assert slug(heading) == anchor


def test_a_broken_link_or_anchor_is_found(tmp_path):
    (tmp_path / "there.md").write_text("# A heading\n\n## Twice\n\n## Twice\n", encoding="utf-8")
    page = tmp_path / "page.md"
    page.write_text("[ok](there.md#a-heading) [ok](there.md#twice-1) ![img](missing.png) [gone](nowhere.md)\n"
                    "[bad anchor](there.md#no-such) [self](#top) `[code](not-a-link.md)` [web](https://example.org)\n"
                    "```\n[fenced](also-not-a-link.md)\n```\n# Top\n", encoding="utf-8")
    found = broken_links(page)
    assert [f.split(": ", 1)[1] for f in found] == ["missing.png (no such file)", "nowhere.md (no such file)",
                                                   "there.md#no-such (no heading with that anchor)"]
