"""An in-process Ray started by geoadapt listens on 127.0.0.1 only, even from a shell without
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER`` and when Ray was imported before geoadapt."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest

pytestmark = pytest.mark.integration

PROBE = """
import ray  # before geoadapt: Ray's constants are read without the variable
import subprocess, time
from geoadapt.sweep.run.runner import init_ray
init_ray(None)
@ray.remote
def f():
    return 1
ray.get([f.remote() for _ in range(4)])
time.sleep(1)
lines = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True).stdout.splitlines()
print("\\n".join(line for line in lines if "ray" in line or "gcs" in line or "python" in line))
ray.shutdown()
"""


@pytest.mark.skipif(shutil.which("ss") is None, reason="needs ss (iproute2) to list listening sockets")
def test_an_in_process_ray_listens_on_loopback_only():
    env = {k: v for k, v in os.environ.items() if k != "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"}
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    sockets = [line.split()[3] for line in out.stdout.splitlines() if line.startswith("LISTEN")]
    assert sockets, out.stdout  # Ray's processes were seen listening
    assert all(s.startswith(("127.0.0.1:", "[::1]:", "[::ffff:127.0.0.1]:")) for s in sockets), sockets
