"""``make setup`` never downloads a CUDA build of torch: it installs from PyTorch's CPU wheel index, falls back to
the configured indexes within seconds when that index cannot be reached (asking for the ``+cpu`` build there), and
takes the default build only when ``TORCH_INDEX`` is set empty. The setup target runs for real, with a stand-in
``pip`` that records what it was asked to install and a probe against servers on 127.0.0.1."""

from __future__ import annotations

import http.server
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

pytestmark = pytest.mark.smoke

ROOT = Path(__file__).resolve().parent.parent
MAKEFILE = ROOT / "Makefile"


def test_every_torch_install_in_the_makefile_names_the_cpu_index_or_the_cpu_build():
    lines = MAKEFILE.read_text(encoding="utf-8").splitlines()
    assert "TORCH_INDEX ?= https://download.pytorch.org/whl/cpu" in lines
    installs = [i for i, line in enumerate(lines) if re.search(r"pip install.*\btorch\b", line)]
    assert installs, "the Makefile installs no torch"
    for i in installs:
        cpu = "--index-url $(TORCH_INDEX)" in lines[i] or "torch==$(TORCH_VERSION)+cpu" in lines[i]
        asked_for_default = any('if [ -z "$(TORCH_INDEX)" ]' in line for line in lines[i - 2:i])
        assert cpu or asked_for_default, f"Makefile:{i + 1}: a torch install without the CPU index"


def _fake_venv(tmp: Path) -> tuple[Path, Path]:
    """A venv whose ``pip`` writes its arguments to a log (one line a call) and whose ``python`` is this one."""
    venv = tmp / "venv"
    (venv / "bin").mkdir(parents=True)
    log = tmp / "pip.log"
    pip = venv / "bin" / "pip"
    pip.write_text(f'#!/bin/sh\necho "$*" >> {log}\n')
    pip.chmod(0o755)
    os.symlink(sys.executable, venv / "bin" / "python")
    return venv, log


def _setup(tmp: Path, **make_vars: str) -> tuple[subprocess.CompletedProcess, list[str]]:
    venv, log = _fake_venv(tmp)
    args = ["make", "-C", str(ROOT), "--no-print-directory", "setup", f"VENV={venv}", "PYTHON=true"]
    args += [f"{key}={value}" for key, value in make_vars.items()]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=60)
    return proc, log.read_text().splitlines() if log.exists() else []


def _torch_installs(calls: list[str]) -> list[str]:
    return [call for call in calls if re.search(r"\btorch==", call)]


@pytest.fixture
def cpu_index():
    """A stand-in for the CPU wheel index on 127.0.0.1, answering ``/torch/`` with 200."""

    class Index(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 (the handler's name)
            self.send_response(200 if self.path == "/whl/cpu/torch/" else 404)
            self.end_headers()

        def log_message(self, *args):
            pass

    server = http.server.HTTPServer(("127.0.0.1", 0), Index)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_port}/whl/cpu"
    server.shutdown()
    server.server_close()


@pytest.fixture
def silent_index():
    """An index on 127.0.0.1 that accepts the connection and never answers (a firewall that drops, a hung proxy)."""
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(8)
    yield f"http://127.0.0.1:{sock.getsockname()[1]}/whl/cpu"
    sock.close()


needs_make = pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")


@needs_make
def test_setup_installs_torch_from_the_cpu_index_when_it_answers(tmp_path, cpu_index):
    proc, calls = _setup(tmp_path, TORCH_INDEX=cpu_index)
    assert proc.returncode == 0, proc.stderr
    assert _torch_installs(calls) == [f"install --quiet torch==2.13.0 --index-url {cpu_index}"]
    assert f"from the CPU wheel index {cpu_index}" in proc.stdout
    assert calls[-1] == "install --quiet -e .[test,bench,metaworld,data]"


@needs_make
def test_setup_falls_back_to_the_cpu_build_on_the_configured_indexes_within_seconds(tmp_path, silent_index):
    proc, calls = _setup(tmp_path, TORCH_INDEX=silent_index, TORCH_INDEX_TIMEOUT="1")
    assert proc.returncode == 0, proc.stderr
    assert _torch_installs(calls) == ["install --quiet torch==2.13.0+cpu"]
    assert f"{silent_index} cannot be reached" in proc.stdout


@needs_make
def test_setup_stops_rather_than_take_a_default_build_when_no_cpu_build_is_found(tmp_path):
    venv, log = _fake_venv(tmp_path)
    (venv / "bin" / "pip").write_text(f'#!/bin/sh\necho "$*" >> {log}\ncase "$*" in *+cpu*) exit 1;; esac\n')
    args = ["make", "-C", str(ROOT), "--no-print-directory", "setup", f"VENV={venv}", "PYTHON=true",
            "TORCH_INDEX=http://127.0.0.1:9/whl/cpu", "TORCH_INDEX_TIMEOUT=1"]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0
    assert _torch_installs(log.read_text().splitlines()) == ["install --quiet torch==2.13.0+cpu"]
    assert "nothing CUDA was downloaded" in proc.stdout
    assert not (venv / ".installed").exists()


@needs_make
def test_an_empty_torch_index_takes_the_default_build_and_says_so(tmp_path):
    proc, calls = _setup(tmp_path, TORCH_INDEX="")
    assert proc.returncode == 0, proc.stderr
    assert _torch_installs(calls) == ["install --quiet torch==2.13.0"]
    assert "this may be a CUDA build" in proc.stdout
