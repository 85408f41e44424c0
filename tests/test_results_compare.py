"""Results tables compared within the across-machine tolerance (``geoadapt report --compare``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from geoadapt.results_compare import compare_tables, read_tables

pytestmark = pytest.mark.exact

DOC = """# Results

## Best configuration per target class

| class | best configuration | seeds | success (mean [95% CI]) |
| --- | --- | ---: | --- |
| obs_align | demo_timesteps=500, optimiser=sgd | 1 | 1.000 (1 seed: no interval) |
| residual | demo_timesteps=2,000, optimiser=sgd | 1 | 0.950 (1 seed: no interval) |

## Demo timesteps needed

| class + optimiser | tried | success at each |
| --- | --- | --- |
| obs_align + sgd | 500, 2000 | 1.00, 0.74 |
"""


def test_tables_are_read_under_their_headings():
    tables = read_tables(DOC)
    assert list(tables) == ["Best configuration per target class", "Demo timesteps needed"]
    assert tables["Demo timesteps needed"] == [["obs_align + sgd", "500, 2000", "1.00, 0.74"]]


def test_a_document_agrees_with_itself_and_within_the_tolerance():
    assert compare_tables(DOC, DOC) == []
    moved = DOC.replace("1.00, 0.74", "1.00, 0.75")  # the cell another CPU gave
    assert compare_tables(DOC, moved) == []
    assert compare_tables(DOC, moved, tolerance=0.0) != []


def test_a_moved_number_a_changed_word_and_a_missing_row_are_named():
    far = DOC.replace("0.950 (1 seed", "0.850 (1 seed")
    (d,) = compare_tables(DOC, far)
    assert d.table == "Best configuration per target class" and d.row == "residual" and "0.950" in d.what
    (d,) = compare_tables(DOC, DOC.replace("optimiser=sgd | 1 | 1.000", "optimiser=cem | 1 | 1.000"))
    assert d.row == "obs_align" and "cem" in d.what
    (d,) = compare_tables(DOC, DOC.replace("| residual | demo_timesteps=2,000, optimiser=sgd | 1 | 0.950 (1 seed: "
                                           "no interval) |\n", ""))
    assert "2 rows against 1" in d.what
    (d,) = compare_tables(DOC, DOC.split("## Demo")[0])
    assert d.table == "Demo timesteps needed" and "only in the first" in d.what


def test_columns_are_matched_by_header_and_a_column_only_one_has_is_named_once():
    newer = DOC.replace("| class + optimiser | tried | success at each |\n| --- | --- | --- |",
                        "| class + optimiser | tried | success at each | seeds |\n| --- | --- | --- | ---: |")
    row = "| obs_align + sgd | 500, 2000 | 1.00, 0.74 |"
    newer = newer.replace(row, row + " 1, 1 |")
    (d,) = compare_tables(newer, DOC)
    assert d.table == "Demo timesteps needed" and d.what == "column 'seeds' only in the first"
    reordered = DOC.replace("| class + optimiser | tried | success at each |",
                            "| class + optimiser | success at each | tried |")
    reordered = reordered.replace(row, "| obs_align + sgd | 1.00, 0.94 | 500, 2000 |")
    (d,) = compare_tables(DOC, reordered)
    assert d.what == "success at each: 1.00, 0.74 against 1.00, 0.94"


def test_the_command_exits_0_1_and_2(tmp_path: Path, cli_in_process):
    a, b = tmp_path / "a.md", tmp_path / "b.md"
    a.write_text(DOC)
    b.write_text(DOC.replace("0.74", "0.75"))
    ok = cli_in_process(["report", "--compare", str(a), str(b)])
    assert ok.returncode == 0 and "0 difference(s)" in ok.stdout
    b.write_text(DOC.replace("0.74", "0.94"))
    bad = cli_in_process(["report", "--compare", str(a), str(b)])
    assert bad.returncode == 1 and "1.00, 0.74 against 1.00, 0.94" in bad.stdout
    missing = cli_in_process(["report", "--compare", str(a), str(tmp_path / "none.md")])
    assert missing.returncode == 2 and "none.md is not a file" in missing.stderr and "Traceback" not in missing.stderr
    assert len(missing.stderr.strip().splitlines()) == 1
    neither = cli_in_process(["report"])
    assert neither.returncode == 2 and "--experiment" in neither.stderr


def test_the_shipped_quickstart_table_reads(tmp_path: Path):
    doc = (Path(__file__).resolve().parent.parent / "docs" / "results" / "quickstart.md").read_text()
    tables = read_tables(doc)
    assert len(tables) >= 3 and compare_tables(doc, doc) == []
