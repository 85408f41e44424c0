"""The CLI's edges, each one line and exit 2 (or the right output), no traceback, nothing written: "did you mean"
for flags, spec keys and names; ``--version``; goals outside the task's workspace; value errors in the project's
words; ``--storage`` where the help says so; text by default and ``--json`` for ``sweep list | status | cancel``;
``rollout --run-id`` of a sweep's parent run; ``sweep run`` of an existing name with a changed spec."""

from __future__ import annotations

import pytest

SPEC = ("name: edges\nsearch: {algorithm: grid}\nspace:\n  demo_timesteps: {grid: [500]}\n"
        "fixed:\n  target_class: obs_align\n  optimiser: cem\n")


def _one_line(proc, needle: str) -> str:
    """The one error line of a refused command (exit 2, no traceback, nothing on stdout)."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert needle in proc.stderr, proc.stderr
    assert proc.stdout == "", proc.stdout
    return proc.stderr.strip()


# -- did you mean: flags -------------------------------------------------------------------------------------------
@pytest.mark.exact
def test_a_mistyped_flag_is_offered_the_close_one(cli_in_process, tmp_path):
    # behind a required flag it leaves missing: the mistyped flag is the cause, and is named
    proc = cli_in_process(["adapt", "--target-class", "obs_align", "--optimizer", "cem"], cwd=tmp_path)
    _one_line(proc, "geoadapt adapt: error: unrecognized argument --optimizer; did you mean --optimiser?")
    # with every required flag given: argparse's "unrecognized arguments" path
    proc = cli_in_process(["adapt", "--target-class", "obs_align", "--optimiser", "cem", "--jsn"])
    _one_line(proc, "unrecognized argument --jsn; did you mean --json?")
    proc = cli_in_process(["sweep", "list", "--jsno"])
    _one_line(proc, "geoadapt sweep list: error: unrecognized argument --jsno; did you mean --json?")
    # nothing close: argparse's own words
    proc = cli_in_process(["sweep", "list", "--zzz"])
    _one_line(proc, "geoadapt sweep list: error: unrecognized arguments: --zzz")
    assert not list(tmp_path.iterdir())  # nothing written


@pytest.mark.exact
def test_a_mistyped_subcommand_or_choice_is_offered_the_close_one(cli_in_process):
    _one_line(cli_in_process(["sweep", "stats"]), "invalid choice: 'stats' (choose from 'run', ")
    _one_line(cli_in_process(["sweep", "stats"]), "; did you mean 'status'?")
    _one_line(cli_in_process(["adaptt"]), "; did you mean 'adapt'?")
    _one_line(cli_in_process(["adapt", "--target-class", "obs_align", "--optimiser", "cem", "--selection", "trian"]),
              "argument --selection: invalid choice: 'trian' (choose from 'train', 'held_out', 'cross_val'); did you "
              "mean 'train'?")


# -- --version -----------------------------------------------------------------------------------------------------
@pytest.mark.exact
def test_version_prints_the_package_version(cli_in_process):
    from geoadapt.version import code_version

    proc = cli_in_process(["--version"])
    assert proc.returncode == 0 and proc.stderr == ""
    version = code_version()
    assert proc.stdout.startswith(f"geoadapt {version.package}"), proc.stdout
    assert len(proc.stdout.strip().splitlines()) == 1
    if version.commit is not None:
        assert version.commit in proc.stdout
