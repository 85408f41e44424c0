"""``geoadapt bench scaling``: trials per minute of one real sweep on a one-node and on a two-node Ray cluster.

The same sweep (default: 16 real trials, obs_align and hard_switch x CEM and SGD x 2 demo sizes x 2 seeds, on the
shipped base-policy store) runs twice, each time on a fresh loopback cluster of 1-CPU nodes started for it:

* ``one_node``: a head node with 1 CPU; ``max_concurrent_trials: 1``, ``rollouts.workers: 1``;
* ``two_nodes``: the same head plus a worker node with 1 CPU; ``max_concurrent_trials: 2``, ``rollouts.workers: 2``.

Each sweep is what a user runs against a cluster, ``geoadapt sweep run SPEC --address ... --tracking-uri ...
--storage ...``, as a subprocess; the driver joins the cluster as a client and brings no CPU of its own, so only
the 1-CPU nodes run trials. Tracking is one temporary sqlite MLflow store (created before the first sweep, so
neither pays for its creation); each sweep has its own storage root and so its own cold demo cache.

Reported per cluster: ``wall_s`` (the command, from launch to exit: Ray connect, actors, the store load, every
trial, the books closed) and ``trials_per_minute`` from it; ``trial_phase_s`` (first trial start to last trial end,
from the MLflow runs) and its rate; the CPU time of the driver and of the nodes' processes, the cores the sweep got
on average (``cores_busy``) and the CPU it spends per trial; which node ran each trial (each trial's process, from
Tune's results, matched to the Tune actors the cluster's GCS lists). ``ratio`` = two-node / one-node trials per
minute (the bar: >= 1.7); ``ratio_ceiling``: the ratio the machine's cores allow, given the CPU the two-node sweep
spent (:func:`ratio_ceiling`).

On a machine with 2 cores, two 1-CPU nodes take both cores: the driver, Ray's own processes (GCS, raylets) and the
MLflow writes then share them with the trials, as does any other load (``loadavg`` is recorded before and after
each sweep), so the ratio measured there is a lower bound of what two machines give.

Each node is started in its own session with a private temp dir; only the processes of those sessions (or naming
that temp dir) are stopped, by pid. The worker node is started as ``ray start --address`` starts one
(``ray._private.node.Node(head=False)``): Ray 2.61's ``ray start --address`` refuses to start a worker node when
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (the variable that keeps Ray on loopback).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

import geoadapt
from geoadapt.commands._args import positive_int
from geoadapt.errors import UsageError

BAR = 1.7
EXPERIMENT = "bench-scaling"
#: target class x optimiser pairs of the built-in sweep
PAIRS = {"target_class": ["obs_align", "hard_switch"], "optimiser": ["cem", "sgd"]}
NOTE = ("two 1-CPU nodes on one machine: on 2 cores they take both, and the driver, Ray's GCS and raylets and the "
        "MLflow writes (and any other load, see loadavg) share them with the trials, so the ratio is a lower bound "
        "of what two machines give")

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


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", type=positive_int, default=16,
                   help="trials of the built-in sweep: 4 pairs x the demo sizes x seeds (default 16)")
    p.add_argument("--demos", default="500,2000", help="the built-in sweep's demo sizes (default 500,2000)")
    p.add_argument("--eval-episodes", type=positive_int, default=10, help="evaluation episodes per trial")
    p.add_argument("--iterations", type=positive_int, default=None, help="optimiser iterations (default: its own)")
    p.add_argument("--spec", default=None, metavar="FILE", help="run this spec instead of the built-in sweep (its "
                   "max_concurrent_trials, rollouts and resources.cpu are set per cluster)")
    p.add_argument("--base-policies", default=None, metavar="DIR", help="base-policy store (default: shipped)")
    p.add_argument("--timeout", type=positive_int, default=1800, metavar="S", help="seconds per sweep at most")


def builtin_spec(trials: int, demos: str, eval_episodes: int, iterations: int | None) -> dict:
    """The built-in sweep as a spec document: every pair x the demo sizes, repeated over seeds up to ``trials``."""
    try:
        sizes = [int(x) for x in demos.split(",")]
    except ValueError:
        raise UsageError(f"--demos: expected comma-separated positive sizes, got {demos!r}") from None
    if not sizes or min(sizes) <= 0:
        raise UsageError(f"--demos: expected comma-separated positive sizes, got {demos!r}")
    per_seed = len(PAIRS["target_class"]) * len(PAIRS["optimiser"]) * len(sizes)
    if trials % per_seed:
        raise UsageError(f"--trials: must be a multiple of {per_seed} (4 pairs x {len(sizes)} demo sizes), "
                         f"got {trials}")
    fixed: dict = {"eval_episodes": eval_episodes}
    if iterations is not None:
        fixed["iterations"] = iterations
    space = {k: {"grid": v} for k, v in PAIRS.items()}
    space["demo_timesteps"] = {"grid": sizes}
    return {"name": EXPERIMENT, "description": "obs_align and hard_switch, CEM and SGD, demo sizes and seeds",
            "fixed": fixed, "space": space, "search": {"algorithm": "grid"}, "repeats": trials // per_seed}


def cluster_spec(doc: dict, nodes: int, store: str | None) -> str:
    """The spec text for a cluster of ``nodes`` 1-CPU nodes: one trial and one rollout worker per node."""
    doc = {k: v for k, v in doc.items() if k != "storage"}  # the bench gives every sweep its own storage root
    doc.update(name=EXPERIMENT, max_concurrent_trials=nodes, rollouts={"workers": nodes, "cpus": 0},
               resources={**(doc.get("resources") or {}), "cpu": 1}, tracking={"experiment": EXPERIMENT})
    if store is not None:
        doc["base_policies"] = store
    return yaml.safe_dump(doc, sort_keys=False)


def _specs(args: argparse.Namespace) -> dict[int, str]:
    """Both clusters' spec texts, validated before anything starts (a bad spec: one line, exit 2)."""
    # the spec model (pydantic) stays out of the CLI's parser build, which imports every bench module
    from geoadapt.sweep.spec import load_spec, parse_spec

    if args.spec is not None:
        loaded = load_spec(args.spec)
        doc = yaml.safe_load(loaded.text)
        path = Path(args.spec)
    else:
        doc = builtin_spec(args.trials, args.demos, args.eval_episodes, args.iterations)
        path = None
    texts = {n: cluster_spec(doc, n, args.base_policies) for n in (1, 2)}
    for text in texts.values():
        parse_spec(text, path)
    return texts


# -- processes --------------------------------------------------------------------------------------------------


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


def _env() -> dict[str, str]:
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
        log_path = self.root / f"{name}.log"
        with open(log_path, "w") as log:
            proc = subprocess.Popen(cmd, env=_env(), stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        self.sids.add(proc.pid)
        try:
            rc = proc.wait(timeout=180)
        except subprocess.TimeoutExpired:
            rc = None
        if rc != 0:
            raise RuntimeError(f"Ray node {name} did not start (rc {rc}): {log_path.read_text()[-2000:]}")

    def probe(self) -> dict:
        out = subprocess.run([sys.executable, "-c", PROBE, self.address], env=_env(), capture_output=True,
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


def _drive(cluster: LocalCluster, spec_text: str, uri: str, timeout: float) -> tuple[dict, float, float]:
    """``geoadapt sweep run`` against the cluster, as a user runs it; its outcome, wall time and CPU time."""
    work = cluster.root / "work"
    work.mkdir()
    spec = work / "scaling.yaml"
    spec.write_text(spec_text)
    cmd = [sys.executable, "-m", "geoadapt.cli", "sweep", "run", str(spec), "--address", cluster.address,
           "--tracking-uri", uri, "--storage", str(work / "sweeps"), "--quiet"]
    start, before = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    driver = subprocess.Popen(cmd, cwd=work, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              start_new_session=True)
    watch = CpuWatch(set(cluster.sids), str(cluster.root), driver.pid)
    cluster.sids.add(driver.pid)
    watch.start()
    try:
        stdout, stderr = driver.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(driver.pid, signal.SIGKILL)
        driver.communicate()
        raise RuntimeError(f"the {cluster.nodes}-node sweep did not finish in {timeout:.0f} s") from None
    finally:
        cluster.nodes_cpu_s = watch.finish()
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)  # the driver is the only child waited for meanwhile
    if driver.returncode != 0:
        raise RuntimeError(f"the {cluster.nodes}-node sweep failed (rc {driver.returncode}): {stderr[-3000:]}")
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return json.loads(stdout.strip().splitlines()[-1]), wall, cpu


# -- what the sweep left ----------------------------------------------------------------------------------------


def trials_per_node(sweep_dir: Path, actors: list[dict]) -> dict[str, int]:
    """Node id -> trials it ran: each trial's process (the ``pid`` of its Tune results) is one of Tune's trial
    actors (``...ImplicitFunc``) that the GCS lists with its node; a trial whose process is not one is counted
    under ``"unplaced"``."""
    node_of = {a["pid"]: a["node_id"] for a in actors if a["class_name"].rsplit(".", 1)[-1] == "ImplicitFunc"}
    counts: dict[str, int] = {}
    for result in sorted(sweep_dir.glob("tune/trial_*/result.json")):
        pids = {json.loads(line)["pid"] for line in result.read_text().splitlines() if line.strip()}
        for node in {node_of.get(pid, "unplaced") for pid in pids}:
            counts[node] = counts.get(node, 0) + 1
    return counts


def _trial_phase(uri: str, parent_id: str) -> tuple[float, float]:
    """Seconds from the sweep's start to its first trial's start, and from that to its last trial's end."""
    from geoadapt.mlflow.runs import MlflowClient  # heavy: only when a bench runs

    client = MlflowClient(uri)
    parent = client.get_run(parent_id)
    children = client.search_runs([parent.info.experiment_id], f"tags.`mlflow.parentRunId` = '{parent_id}'")
    first = min(c.info.start_time for c in children)
    last = max(c.info.end_time or c.info.start_time for c in children)
    return (first - parent.info.start_time) / 1000.0, (last - first) / 1000.0


def _trial_work_s(sweep_dir: Path) -> float:
    return sum(json.loads(p.read_text())["metrics"].get("time/trial_fn_s", 0.0)
               for p in (sweep_dir / "done").glob("*.json"))


def measure(root: Path, nodes: int, spec_text: str, uri: str, timeout: float) -> dict:
    """Start a ``nodes``-node cluster, run the sweep on it, read what it left, stop it."""
    cluster = LocalCluster(root / f"c{nodes}", nodes)
    start = time.perf_counter()
    try:
        cluster.start()
        cluster_start_s = time.perf_counter() - start
        load_before = os.getloadavg()
        outcome, wall, driver_cpu = _drive(cluster, spec_text, uri, timeout)
        load_after, nodes_cpu = os.getloadavg(), cluster.nodes_cpu_s
        probe = cluster.probe()
    finally:
        cluster.stop()
    sweep_dir = Path(outcome["sweep_dir"])
    per_node = trials_per_node(sweep_dir, probe["actors"])
    startup, phase = _trial_phase(uri, outcome["parent_run_id"])
    finished = outcome["finished"]
    return {"nodes": nodes, "nodes_alive": sum(n["alive"] for n in probe["nodes"]),
            "cpus": sum(n["cpus"] for n in probe["nodes"] if n["alive"]), "max_concurrent_trials": nodes,
            "trials": outcome["trials"], "finished": finished, "failed": outcome["failed"],
            "trials_per_node": per_node, "nodes_used": len(set(per_node) - {"unplaced"}),
            "cluster_start_s": round(cluster_start_s, 2), "wall_s": round(wall, 2),
            "sweep_wall_s": outcome["wall_s"], "startup_s": round(startup, 2), "trial_phase_s": round(phase, 2),
            "trial_work_s": round(_trial_work_s(sweep_dir), 2), "driver_cpu_s": round(driver_cpu, 2),
            "nodes_cpu_s": round(nodes_cpu, 2), "cores_busy": round((driver_cpu + nodes_cpu) / wall, 2),
            "cpu_s_per_trial": round((driver_cpu + nodes_cpu) / max(finished, 1), 2),
            "driver_cpu_s_per_trial": round(driver_cpu / max(finished, 1), 2),
            "trials_per_minute": 60.0 * finished / wall, "trials_per_minute_trial_phase": 60.0 * finished / phase,
            "loadavg_before": list(load_before), "loadavg_after": list(load_after), "best": outcome["best"]}


def run(args: argparse.Namespace) -> dict:
    texts = _specs(args)
    root = Path(tempfile.mkdtemp(prefix="gsc-", dir="/tmp"))  # short: Ray's socket paths are limited to 107 bytes
    uri = f"sqlite:///{root / 'mlflow.db'}"
    try:
        from geoadapt.mlflow.runs import MlflowClient  # heavy: only when a bench runs

        MlflowClient(uri).search_experiments()  # creates the store's tables now, outside both measurements
        one = measure(root, 1, texts[1], uri, args.timeout)
        two = measure(root, 2, texts[2], uri, args.timeout)
    except BaseException:
        print(f"geoadapt bench scaling: the nodes' logs and the sweeps are kept in {root}", file=sys.stderr)
        raise
    shutil.rmtree(root, ignore_errors=True)
    ratio = two["trials_per_minute"] / one["trials_per_minute"]
    cores = os.cpu_count() or 1
    return {"cpu_count": cores, "root": str(root), "one_node": one, "two_nodes": two, "ratio": ratio,
            "ratio_trial_phase": two["trials_per_minute_trial_phase"] / one["trials_per_minute_trial_phase"],
            "ratio_ceiling": ratio_ceiling(one, two, cores), "bar": BAR, "meets_bar": ratio >= BAR, "note": NOTE}


def ratio_ceiling(one: dict, two: dict, cores: int) -> float:
    """The largest ratio this machine allows the two-node sweep, given the CPU it spent: its driver's and its
    nodes' CPU seconds, done by ``cores`` cores with none idle, take at least ``cpu / cores`` seconds of wall time,
    so its trials per minute are at most ``trials / (cpu / cores)``. On a machine with as many cores as the
    clusters have nodes, a ratio above this ceiling is out of reach however well the trials are packed."""
    floor_s = (two["driver_cpu_s"] + two["nodes_cpu_s"]) / cores
    return (two["trials"] / floor_s * 60.0) / one["trials_per_minute"]
