"""The test tiers: a run with a test in no tier or in two stops at collection and names each such test."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.exact

CONFTEST = Path(__file__).with_name("conftest.py")
SUITE = '''
import pytest

def test_none():
    pass

@pytest.mark.exact
@pytest.mark.smoke
def test_two():
    pass

@pytest.mark.smoke
@pytest.mark.parametrize("x", [1, pytest.param(2, marks=pytest.mark.learning)])
def test_param(x):
    pass

@pytest.mark.integration
def test_one():
    pass
'''


def run_pytest(root: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-W", "ignore", *args,
                           str(root)], cwd=root, capture_output=True, text=True, timeout=120)


def test_a_test_in_no_tier_or_in_two_stops_the_run_and_is_named(tmp_path):
    shutil.copy(CONFTEST, tmp_path / "conftest.py")
    (tmp_path / "test_suite.py").write_text(SUITE)
    for args in ((), ("-m", "integration")):  # checked before -m deselects anything
        proc = run_pytest(tmp_path, *args)
        assert proc.returncode == pytest.ExitCode.USAGE_ERROR, proc.stdout + proc.stderr
        assert "3 test(s) need exactly one tier marker" in proc.stderr, proc.stderr
        named = {line.strip().rsplit(": ", 1)[0] for line in proc.stderr.splitlines() if line.startswith("  test_")}
        assert named == {"test_suite.py::test_none", "test_suite.py::test_two", "test_suite.py::test_param[2]"}
        assert "test_suite.py::test_none: no tier" in proc.stderr
        assert "test_suite.py::test_two: exact, smoke" in proc.stderr
    (tmp_path / "test_suite.py").write_text("import pytest\n\npytestmark = pytest.mark.smoke\n\n\n"
                                            "def test_whole_file():\n    pass\n")
    proc = run_pytest(tmp_path)
    assert proc.returncode == 0 and "1 passed" in proc.stdout, proc.stdout + proc.stderr
