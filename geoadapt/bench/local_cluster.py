"""Loopback Ray clusters of 1-CPU nodes for a benchmark or a test: :class:`LocalCluster` starts and stops them,
:class:`CpuWatch` reads the CPU time of their processes from /proc, and the process helpers find them by session.

Each node is started in its own session with a private temp dir; only the processes of those sessions (or naming
that temp dir) are stopped, by pid. The worker node is started as ``ray start --address`` starts one
(``ray._private.node.Node(head=False)``): Ray 2.61's ``ray start --address`` refuses to start a worker node when
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (the variable that keeps Ray on loopback).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import geoadapt

# `ray start --address` minus its platform check (module docstring): the same RayParams -> Node(head=False).
WORKER_NODE = """\
import json, sys
import ray._private.node, ray._private.parameter
params = ray._private.parameter.RayParams(**json.loads(sys.argv[1]))
ray._private.node.Node(params, head=False, shutdown_at_exit=False, spawn_reaper=False, connect_only=False)
"""

# A driver that reads the cluster's nodes and actors (dead ones included) from the GCS.
PROBE = """\
import json, sys
import ray
ray.init(address=sys.argv[1], log_to_driver=False, logging_level="ERROR")
from ray._private import state
nodes = [{"node_id": n["NodeID"], "alive": n["Alive"], "ip": n["NodeManagerAddress"],
          "cpus": n["Resources"].get("CPU", 0)} for n in ray.nodes()]
actors = [{"class_name": a["ActorClassName"], "node_id": a["Address"]["NodeID"], "pid": a["Pid"]}
          for a in state.actors().values()]
print(json.dumps({"nodes": nodes, "actors": actors}))
"""


def free_ports(n: int) -> list[int]:
    socks = []
    for _ in range(n):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def cluster_env() -> dict[str, str]:
    """Loopback-only Ray, the geoadapt that runs this bench on every node, one thread per process, and no
    cluster, tracking server or demo cache inherited from the caller."""
    drop = ("MLFLOW_TRACKING_URI", "RAY_ADDRESS", "GEOADAPT_CACHE_DIR")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    root = str(Path(geoadapt.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    env.update(RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0", RAY_USAGE_STATS_ENABLED="0", PYTHONUNBUFFERED="1",
               OMP_NUM_THREADS="1")
    return env


def read_proc(path: str) -> bytes | None:
    """A /proc file's bytes, None once the process is gone."""
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError:
        return None


def session_of(pid: int) -> int | None:
    """The session id of ``pid`` (None: gone); every node of a cluster here runs in a session of its own."""
    stat = read_proc(f"/proc/{pid}/stat")
    if stat is None:
        return None
    return int(stat.rsplit(b")", 1)[1].split()[3])  # fields after "(comm)": state ppid pgrp session


def processes_of(sids: set[int], marker: str | None = None) -> list[int]:
    """Pids in the given sessions, and any process whose command line names ``marker`` (a private temp dir)."""
    out = []
    for name in os.listdir("/proc"):
        if not name.isdigit() or int(name) == os.getpid():
            continue
        pid = int(name)
        if session_of(pid) in sids or (marker is not None
                                        and marker.encode() in (read_proc(f"/proc/{pid}/cmdline") or b"")):
            out.append(pid)
    return out


def start_in_session(cmd: list[str], log_path: Path, env: dict[str, str], what: str, sids: set[int],
                     timeout: float = 180.0, cwd: Path | None = None) -> None:
    """Run a Ray starter (``ray start``, a node script) in a session of its own, its output in ``log_path``, and
    wait for it to exit (the daemons it starts stay, in that session, whose id joins ``sids`` at once, so that a
    stop finds them even when the starter fails). A starter that fails or hangs is a RuntimeError naming ``what``,
    with the log's tail."""
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    sids.add(proc.pid)
    wait_started(proc, log_path, what, timeout)


def wait_started(proc: subprocess.Popen, log_path: Path, what: str, timeout: float = 180.0) -> None:
    """Wait for a Ray starter to exit; one that fails or hangs is a RuntimeError naming ``what``, with its log's
    tail."""
    try:
        rc = proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        rc = None
    if rc != 0:
        raise RuntimeError(f"{what} did not start (rc {rc}): {log_path.read_text()[-3000:]}")


def _signal_all(pids: list[int], sig: int) -> None:
    for pid in pids:
        try:
            os.kill(pid, sig)
        except (ProcessLookupError, PermissionError):
            pass


class CpuWatch(threading.Thread):
    """CPU seconds the nodes' processes (trials, rollout workers, Ray's daemons) spend while a sweep runs, polled
    from /proc once a second: Ray's worker processes are not reaped by a process of the node sessions, so their
    time is read while they live (a process's last second before it ends is missed)."""

    def __init__(self, sids: set[int], marker: str, driver_sid: int) -> None:
        super().__init__(daemon=True)
        self.sids, self.marker, self.driver_sid = sids, marker, driver_sid
        self.first: dict[tuple[int, bytes], int] = {}
        self.last: dict[tuple[int, bytes], int] = {}
        self.done = threading.Event()
        self.sample(initial=True)  # what the nodes had spent before the sweep is not the sweep's

    def sample(self, initial: bool = False) -> None:
        for pid in processes_of(self.sids, self.marker):
            stat = read_proc(f"/proc/{pid}/stat")
            if stat is None or session_of(pid) == self.driver_sid:
                continue
            fields = stat.rsplit(b")", 1)[1].split()  # from field 3 (state) on
            key = (pid, fields[19])  # pid and start time: a reused pid is another process
            ticks = int(fields[11]) + int(fields[12])  # utime + stime
            self.last[key] = ticks
            self.first.setdefault(key, ticks if initial else 0)

    def run(self) -> None:
        while not self.done.wait(1.0):
            self.sample()

    def finish(self) -> float:
        self.done.set()
        self.join(timeout=10)
        self.sample()
        return sum(self.last[k] - self.first[k] for k in self.last) / os.sysconf("SC_CLK_TCK")


@dataclass
class LocalCluster:
    """``nodes`` 1-CPU Ray nodes on 127.0.0.1 under ``root`` (a short path: Ray's unix sockets live in it)."""

    root: Path
    nodes: int
    address: str = ""
    sids: set[int] = field(default_factory=set)
    nodes_cpu_s: float = 0.0  # CPU seconds of the nodes' processes during the last sweep (:class:`CpuWatch`)

    def start(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        ports = free_ports(5)
        self.address = f"127.0.0.1:{ports[0]}"
        cmd = [str(Path(sys.executable).parent / "ray"), "start", "--head", "--node-ip-address=127.0.0.1",
               f"--port={ports[0]}", "--num-cpus=1", "--include-dashboard=false", f"--temp-dir={self.root / 'n0'}",
               f"--dashboard-agent-listen-port={ports[1]}", f"--dashboard-agent-grpc-port={ports[2]}",
               f"--metrics-export-port={ports[3]}", f"--runtime-env-agent-port={ports[4]}",
               "--object-store-memory=200000000", "--disable-usage-stats"]
        self._run(cmd, "n0")
        for i in range(1, self.nodes):
            ports = free_ports(4)
            params = {"gcs_address": self.address, "node_ip_address": "127.0.0.1", "num_cpus": 1,
                      "temp_dir": str(self.root / f"n{i}"), "dashboard_agent_listen_port": ports[0],
                      "metrics_agent_port": ports[1], "metrics_export_port": ports[2],
                      "runtime_env_agent_port": ports[3], "object_store_memory": 200_000_000}
            self._run([sys.executable, "-c", WORKER_NODE, json.dumps(params)], f"n{i}")

    def _run(self, cmd: list[str], name: str) -> None:
        """Start a node in its own session and wait for its starter to exit (the node's daemons stay)."""
        start_in_session(cmd, self.root / f"{name}.log", cluster_env(), f"Ray node {name}", self.sids)

    def probe(self) -> dict:
        out = subprocess.run([sys.executable, "-c", PROBE, self.address], env=cluster_env(), capture_output=True,
                             text=True, timeout=180)
        if out.returncode != 0:
            raise RuntimeError(f"probing the cluster at {self.address} failed: {out.stderr[-2000:]}")
        return json.loads(out.stdout.strip().splitlines()[-1])

    def stop(self) -> None:
        """SIGTERM what this cluster started (by session / temp dir), SIGKILL what is left after 10 s."""
        deadline = time.monotonic() + 15
        while pids := processes_of(self.sids, str(self.root)):
            _signal_all(pids, signal.SIGKILL if time.monotonic() > deadline - 5 else signal.SIGTERM)
            if time.monotonic() > deadline:
                raise RuntimeError(f"could not stop the Ray processes {pids}")
            time.sleep(0.5)
