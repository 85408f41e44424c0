"""A process's exit skips the interpreter's last collections (geoadapt.exiting)."""

from __future__ import annotations

import subprocess
import sys

import pytest

pytestmark = pytest.mark.exact

PROBE = """
import atexit, gc
atexit.register(lambda: print("frozen" if gc.get_freeze_count() > 0 else "not frozen"))
{setup}
"""


@pytest.mark.parametrize(("setup", "expected"), [
    ("", "not frozen"),
    ("from geoadapt.exiting import freeze_at_exit\nfreeze_at_exit()\nn = atexit._ncallbacks()\nfreeze_at_exit()\n"
     "print('once' if atexit._ncallbacks() == n else 'twice')", "once\nfrozen"),
    ("import geoadapt.sweep.run.trainable", "frozen"),  # every trial actor imports it
])
def test_the_collector_is_frozen_at_exit_once_registered(setup, expected):
    """The probe's handler, registered first, runs last: it sees the collector frozen by ``freeze_at_exit``
    (registered once however often it is called)."""
    out = subprocess.run([sys.executable, "-c", PROBE.format(setup=setup)], capture_output=True, text=True, check=True)
    assert out.stdout.strip().startswith(expected), out.stdout
