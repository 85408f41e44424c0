"""The deployment topology, natively: a two-node Ray cluster on this machine (1 CPU per node, both bound to
127.0.0.1), a real ``mlflow server`` (sqlite database, proxied artifacts) and a small sweep run through the CLI
``geoadapt sweep run SPEC --address ... --tracking-uri ...``.

What is checked: two alive nodes; trials and rollout workers ran on both nodes; every trial arrived in MLflow as
exactly one run with params, metrics and artifacts; the tracking URI reached the processes the sweep runs on the
worker node (it is given only on the driver's command line, never in the nodes' environment); nothing that this
test started listens beyond 127.0.0.1.

The head node is started with ``ray start --head``. The worker node is started by the same code ``ray start
--address`` runs (``ray._private.node.Node(head=False)``), because Ray 2.61's ``ray start --address`` refuses to
start a worker node when ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (the variable that keeps Ray on loopback) and,
without it, rewrites 127.0.0.1 to the machine's external address. Each node is its own session (``setsid``) with
a private ``--temp-dir``: the processes of a node are found by their session id (and temp dir) and only those are
stopped, by pid; no global ``ray stop``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from faults import TESTS_DIR

from geoadapt.bench.local_cluster import free_ports, processes_of, read_proc, session_of, wait_started

# the multi-node tests: ~75 s on 2 shared cores (two Ray nodes, an MLflow server, a 4-trial sweep)
pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]

PY = sys.executable
RAY = str(Path(PY).parent / "ray")
GEOADAPT = str(Path(PY).parent / "geoadapt")
EXPERIMENT = "geoadapt-multinode"
#: the sweep's actors (Tune's function-trainable actor runs the trials); Ray's own agents are not the sweep's
SWEEP_ACTORS = {"ImplicitFunc", "RolloutWorker", "BasePolicyActor"}
SPEC = """\
# Modelled on sweeps/example.yaml, with tiny trials: 2 target classes x 2 optimisers = 4 trials.
name: multinode
description: obs_align and hard_switch, CEM and SGD, across a two-node cluster
targets: [[21.21, 21.21]]
fixed:
  demo_timesteps: 100
  iterations: 2
  eval_episodes: 8
space:
  target_class: {grid: [obs_align, hard_switch]}
  optimiser: {grid: [cem, sgd]}
  optim.population: {grid: [8], when: {optimiser: cem}}
  epsilon: {grid: [0.2], when: {target_class: hard_switch}}
search:
  algorithm: grid
metric: eval/success_rate
mode: max
resources: {cpu: 1}
max_concurrent_trials: 2
failure: {max_retries: 1}
tracking: {experiment: geoadapt-multinode}
"""

# `ray start --address` minus its platform check (module docstring): the same RayParams -> Node(head=False).
WORKER_NODE = """\
import json, sys
import ray._private.node, ray._private.parameter
params = ray._private.parameter.RayParams(**json.loads(sys.argv[1]))
node = ray._private.node.Node(params, head=False, shutdown_at_exit=False, spawn_reaper=False, connect_only=False)
print(node.node_id, flush=True)
"""

# A driver that reads the cluster's nodes and actors from the GCS (the head runs without a dashboard).
PROBE = """\
import json, sys
import ray
ray.init(address=sys.argv[1], log_to_driver=False, logging_level="ERROR")
from ray._private import state
nodes = [{"node_id": n["NodeID"], "alive": n["Alive"], "ip": n["NodeManagerAddress"],
          "cpus": n["Resources"].get("CPU", 0)}
         for n in ray.nodes()]
actors = [{"class_name": a["ActorClassName"], "node_id": a["Address"]["NodeID"], "pid": a["Pid"], "state": a["State"],
           "name": a.get("Name", "")} for a in state.actors().values()]
print(json.dumps({"nodes": nodes, "actors": actors}))
"""


def _env() -> dict[str, str]:
    """The nodes' and the driver's environment: loopback-only Ray, and no tracking URI (it must come from the CLI)."""
    env = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "RAY_ADDRESS")}
    env.update(RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0", RAY_USAGE_STATS_ENABLED="0", PYTHONUNBUFFERED="1")
    return env


def _pids() -> list[int]:
    return [int(p) for p in os.listdir("/proc") if p.isdigit()]


def _session_pids(sids: set[int], marker: str | None = None) -> list[int]:
    """Pids in the given sessions, and any process whose command line names ``marker`` (the private temp dir)."""
    return processes_of(sids, marker)


def _stop(sids: set[int], marker: str | None) -> None:
    """SIGTERM the processes this test started (by session / temp dir), then SIGKILL what is left."""
    deadline = time.monotonic() + 15
    sig = signal.SIGTERM
    while True:
        pids = _session_pids(sids, marker)
        if not pids:
            return
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        time.sleep(0.5)
        if time.monotonic() > deadline - 5:
            sig = signal.SIGKILL
        if time.monotonic() > deadline:
            return


def _listeners() -> list[tuple[str, int]]:
    """``(local address, pid)`` of every listening TCP socket whose process is visible (``ss -ltnp``)."""
    out = subprocess.run(["ss", "-Htlnp"], capture_output=True, text=True, timeout=10).stdout
    rows = []
    for line in out.splitlines():
        parts = line.split()
        if len(parts) < 6 or "pid=" not in line:
            continue
        local = parts[3]
        for chunk in line.split("pid=")[1:]:
            rows.append((local, int(chunk.split(",")[0])))
    return rows


def _loopback(local: str) -> bool:
    host = local.rsplit(":", 1)[0].strip("[]")
    return host in ("127.0.0.1", "::ffff:127.0.0.1")


@dataclass
class Seen:
    """What the watcher saw while the sweep ran: Ray worker processes per session and their tracking URI."""

    procs: dict[int, dict] = field(default_factory=dict)  # pid -> {"sid", "titles", "tracking_uri"}
    listeners: set[tuple[str, int, int]] = field(default_factory=set)  # (local address, pid, sid)


class Watcher(threading.Thread):
    """Polls /proc for the Ray workers of the two node sessions (their process titles ``ray::Class.method``),
    reads each one's MLFLOW_TRACKING_URI from its environment, and samples ``ss -ltnp``."""

    def __init__(self, sids: set[int]) -> None:
        super().__init__(daemon=True)
        self.sids = sids
        self.seen = Seen()
        self.stop_event = threading.Event()

    def run(self) -> None:
        last_ss = 0.0
        while not self.stop_event.is_set():
            self.scan()
            if time.monotonic() - last_ss > 2.0:
                self.sample_listeners()
                last_ss = time.monotonic()
            time.sleep(0.1)

    def scan(self) -> None:
        for pid in _pids():
            sid = session_of(pid)
            if sid not in self.sids:
                continue
            cmdline = read_proc(f"/proc/{pid}/cmdline") or b""
            title = cmdline.split(b"\0")[0].decode(errors="replace")
            if not title.startswith("ray::") or title.startswith("ray::IDLE"):
                continue
            rec = self.seen.procs.setdefault(pid, {"sid": sid, "titles": set(), "tracking_uri": None})
            rec["titles"].add(title.split()[0])
            environ = read_proc(f"/proc/{pid}/environ")
            if environ is not None:
                env = dict(kv.split(b"=", 1) for kv in environ.split(b"\0") if b"=" in kv)
                rec["tracking_uri"] = env.get(b"MLFLOW_TRACKING_URI", b"").decode() or None

    def sample_listeners(self) -> None:
        for local, pid in _listeners():
            sid = session_of(pid)
            if sid in self.sids:
                self.seen.listeners.add((local, pid, sid))

    def finish(self) -> Seen:
        self.stop_event.set()
        self.join(timeout=10)
        self.sample_listeners()
        return self.seen

    def classes(self, sid: int) -> set[str]:
        """Actor classes whose methods ran in processes of session ``sid``."""
        return {t.removeprefix("ray::").split(".")[0] for r in self.seen.procs.values() if r["sid"] == sid
                for t in r["titles"]}


@dataclass
class Cluster:
    address: str
    head_sid: int
    worker_sid: int
    head_node_id: str
    worker_node_id: str
    temp_root: str


def _node_id_of(sid: int) -> str:
    for pid in _session_pids({sid}):
        cmd = (read_proc(f"/proc/{pid}/cmdline") or b"").split(b"\0")
        if cmd and cmd[0].endswith(b"/raylet"):
            for arg in cmd:
                if arg.startswith(b"--node_id="):
                    return arg.split(b"=", 1)[1].decode()
    raise AssertionError(f"no raylet in session {sid}")


def _start_head(root: Path, ports: list[int]) -> subprocess.Popen:
    cmd = [RAY, "start", "--head", "--node-ip-address=127.0.0.1", f"--port={ports[0]}", "--num-cpus=1",
           "--include-dashboard=false", f"--temp-dir={root / 'head'}", f"--dashboard-agent-listen-port={ports[1]}",
           f"--dashboard-agent-grpc-port={ports[2]}", f"--metrics-export-port={ports[3]}",
           f"--runtime-env-agent-port={ports[4]}", "--object-store-memory=200000000", "--disable-usage-stats"]
    log = open(root / "head-start.log", "w")
    return subprocess.Popen(cmd, env=_env(), stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _start_worker(root: Path, address: str, ports: list[int]) -> subprocess.Popen:
    params = {"gcs_address": address, "node_ip_address": "127.0.0.1", "num_cpus": 1,
              "temp_dir": str(root / "worker"), "dashboard_agent_listen_port": ports[5],
              "metrics_agent_port": ports[6], "metrics_export_port": ports[7], "runtime_env_agent_port": ports[8],
              "object_store_memory": 200_000_000}
    log = open(root / "worker-start.log", "w")
    return subprocess.Popen([PY, "-c", WORKER_NODE, json.dumps(params)], env=_env(), stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)


def _wait(proc: subprocess.Popen, log: Path, what: str, timeout: float = 120) -> None:
    wait_started(proc, log, what, timeout)


def _probe(address: str) -> dict:
    out = subprocess.run([PY, "-c", PROBE, address], env=_env(), capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def multinode(request, tmp_path_factory):
    """The cluster, the server, the sweep: everything runs once; the tests read what it left."""
    # a short root: Ray's unix sockets live under the temp dir and their paths are limited to 107 bytes
    root = Path(tempfile.mkdtemp(prefix="gmn-", dir="/tmp"))
    work = tmp_path_factory.mktemp("multinode")
    ports = free_ports(9)
    address = f"127.0.0.1:{ports[0]}"
    sids: set[int] = set()
    t0 = time.perf_counter()
    head = _start_head(root, ports)
    sids.add(head.pid)
    watcher = None
    try:
        uri = request.getfixturevalue("mlflow_server")  # starts (~16 s) while the head node starts
        _wait(head, root / "head-start.log", "ray start --head")
        worker = _start_worker(root, address, ports)
        sids.add(worker.pid)
        _wait(worker, root / "worker-start.log", "worker node")
        cluster = Cluster(address, head.pid, worker.pid, _node_id_of(head.pid), _node_id_of(worker.pid), str(root))
        t_cluster = time.perf_counter() - t0

        spec = work / "multinode.yaml"
        spec.write_text(SPEC)
        watcher = Watcher(sids)
        watcher.start()
        t1 = time.perf_counter()
        driver = subprocess.Popen([GEOADAPT, "sweep", "run", str(spec), "--address", address, "--tracking-uri", uri,
                                   "--quiet"], cwd=work, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True, start_new_session=True)
        sids.add(driver.pid)
        watcher.sids = set(sids)
        try:
            stdout, stderr = driver.communicate(timeout=240)
        except subprocess.TimeoutExpired:
            driver.kill()
            stdout, stderr = driver.communicate()
        t_sweep = time.perf_counter() - t1
        seen = watcher.finish()
        probe = _probe(address)  # while the cluster is still up
        listeners = {(local, pid) for local, pid in _listeners() if session_of(pid) in sids}
        sys.stderr.write(f"\nmultinode: cluster up in {t_cluster:.1f} s, sweep {t_sweep:.1f} s\n")
        yield {"cluster": cluster, "uri": uri, "work": work, "rc": driver.returncode, "stdout": stdout,
               "stderr": stderr, "seen": seen, "watcher": watcher, "probe": probe, "listeners": listeners,
               "sids": set(sids)}
    finally:
        if watcher is not None and watcher.is_alive():
            watcher.finish()
        _stop(sids, str(root))
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="module")
def outcome(multinode) -> dict:
    assert multinode["rc"] == 0, multinode["stderr"][-4000:]
    return json.loads(multinode["stdout"].strip().splitlines()[-1])


def test_cluster_has_two_alive_nodes(multinode):
    cluster = multinode["cluster"]
    alive = [n for n in multinode["probe"]["nodes"] if n["alive"]]
    assert len(alive) == 2
    assert {n["node_id"] for n in alive} == {cluster.head_node_id, cluster.worker_node_id}
    assert all(n["ip"] == "127.0.0.1" and n["cpus"] == 1 for n in alive)


def test_sweep_finishes_every_trial(outcome):
    assert outcome["trials"] == 4 and outcome["finished"] == 4 and outcome["failed"] == 0
    assert not outcome["interrupted"]


def test_trials_and_rollout_workers_ran_on_both_nodes(multinode, outcome):
    cluster = multinode["cluster"]
    watcher = multinode["watcher"]
    # from the GCS: every actor of the sweep with the node it lived on
    actors = multinode["probe"]["actors"]
    nodes_of = {}
    for a in actors:
        nodes_of.setdefault(a["class_name"], set()).add(a["node_id"])
    both = {cluster.head_node_id, cluster.worker_node_id}
    assert nodes_of.get("RolloutWorker") == both, nodes_of
    assert len([a for a in actors if a["class_name"] == "RolloutWorker"]) == 2
    assert nodes_of.get("ImplicitFunc") == both, nodes_of  # Tune's function-trainable actors (the trials)
    # from the processes themselves: rollouts evaluated and trials trained in each node's session
    for sid in (cluster.head_sid, cluster.worker_sid):
        classes = watcher.classes(sid)
        assert {"RolloutWorker", "ImplicitFunc"} <= classes, (sid, classes)
    # every trial's results name the process it ran in; each trial ran on a node of the cluster, both nodes used
    sweep_dir = Path(outcome["sweep_dir"])
    trial_sids = set()
    procs = multinode["seen"].procs
    for result in sweep_dir.glob("tune/trial_*/result.json"):
        pids = {json.loads(line)["pid"] for line in result.read_text().splitlines() if line.strip()}
        for pid in pids:
            assert pid in procs, f"trial {result.parent.name} ran in an unseen process {pid}"
            trial_sids.add(procs[pid]["sid"])
    assert trial_sids == {cluster.head_sid, cluster.worker_sid}


def test_every_trial_arrives_in_mlflow_exactly_once(multinode, outcome):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(multinode["uri"])
    exp = client.get_experiment_by_name(EXPERIMENT)
    parents = client.search_runs([exp.experiment_id], "tags.`geoadapt.role` = 'sweep'")
    assert len(parents) == 1 and parents[0].info.run_id == outcome["parent_run_id"]
    assert parents[0].info.status == "FINISHED"
    children = client.search_runs([exp.experiment_id], f"tags.`mlflow.parentRunId` = '{outcome['parent_run_id']}'")
    assert len(children) == 4
    assert len({c.data.tags["geoadapt.trial_key"] for c in children}) == 4
    all_trial_runs = client.search_runs([exp.experiment_id], "tags.`geoadapt.role` = 'trial'")
    assert len(all_trial_runs) == 4  # no stray or duplicated run anywhere in the experiment
    pairs = set()
    for child in children:
        assert child.info.status == "FINISHED"
        params = child.data.params
        pairs.add((params["target_class"], params["optimiser"]))
        assert params["demo_timesteps"] == "100" and params["eval_episodes"] == "8"
        for key in ("eval/success_rate", "eval/mean_return", "train/loss", "time/wall_s"):
            assert key in child.data.metrics, key
        assert child.data.metrics["eval/episodes"] == 8  # the chunks of both rollout workers, combined
        assert len({m.step for m in client.get_metric_history(child.info.run_id, "train/loss")}) >= 2
        assert child.info.artifact_uri.startswith("mlflow-artifacts:")  # proxied through the server
        assert {"adapter.npz", "config.json", "episode.gif"} <= {a.path for a in client.list_artifacts(
            child.info.run_id)}
    assert pairs == {("obs_align", "cem"), ("obs_align", "sgd"), ("hard_switch", "cem"), ("hard_switch", "sgd")}
    models = client.search_logged_models([exp.experiment_id])  # the driver assembled one from each trial's files
    assert sorted(m.source_run_id for m in models) == sorted(c.info.run_id for c in children)


def test_tracking_uri_reaches_the_worker_node(multinode, outcome):
    """The URI is only on the driver's command line (the nodes and the driver run without MLFLOW_TRACKING_URI);
    the sweep must hand it to the processes it runs on every node."""
    cluster = multinode["cluster"]
    procs = multinode["seen"].procs
    sweep_procs = [r for r in procs.values() if r["sid"] in (cluster.head_sid, cluster.worker_sid)
                   and {t.removeprefix("ray::").split(".")[0] for t in r["titles"]} & SWEEP_ACTORS]
    assert any(r["sid"] == cluster.worker_sid for r in sweep_procs), "no sweep process seen on the worker node"
    for rec in sweep_procs:
        assert rec["tracking_uri"] == multinode["uri"], rec


def test_nothing_listens_beyond_loopback(multinode):
    seen = multinode["seen"].listeners | {(local, pid, session_of(pid)) for local, pid in multinode["listeners"]}
    sids = multinode["sids"]
    assert {sid for _, _, sid in seen} >= {multinode["cluster"].head_sid, multinode["cluster"].worker_sid}
    wide = sorted((local, pid) for local, pid, sid in seen if sid in sids and not _loopback(local))
    assert not wide, f"listening beyond 127.0.0.1: {wide}"
    # the MLflow server (its own session): every socket of it on loopback
    port = int(multinode["uri"].rsplit(":", 1)[1])
    server_pids = [pid for local, pid in _listeners() if local.endswith(f":{port}")]
    assert server_pids
    server_sids = {session_of(pid) for pid in server_pids}
    server = [(local, pid) for local, pid in _listeners() if session_of(pid) in server_sids]
    assert server and all(_loopback(local) for local, _ in server), server


@pytest.mark.skipif(shutil.which("docker-compose") is None and not os.environ.get("CI"),
                    reason="Debian's docker-compose package is not installed")
def test_compose_shares_the_sweep_storage_at_one_path():
    """Tune's storage path (the sweep directory) must be one filesystem at one path on every node: the head, the
    workers and the launcher mount the same volume at the same place, and the launcher's sweeps live under it."""
    import yaml

    proc = subprocess.run([shutil.which("docker-compose") or "docker-compose", "--env-file", ".env.example", "-f",
                           "docker-compose.yml", "--profile", "launch", "config"], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    services = yaml.safe_load(proc.stdout)["services"]

    def mounts(svc: dict) -> set[tuple[str, str]]:
        out = set()
        for v in svc.get("volumes", []):
            if isinstance(v, dict):
                out.add((v["source"], v["target"]))
            else:
                source, target = v.split(":")[:2]
                out.add((source, target))
        return out

    shared = mounts(services["ray-head"]) & mounts(services["ray-worker"]) & mounts(services["launcher"])
    assert [m for m in shared if m[0] == "sweeps-state"], shared
    target = next(t for s, t in shared if s == "sweeps-state")
    command = services["launcher"]["command"]
    command = " ".join(command) if isinstance(command, list) else command
    storage = command.split("--storage", 1)[1].split()[0].strip('"')
    assert storage == target or storage.startswith(target + "/"), (storage, target)


# -- a worker node lost mid-sweep (last: it leaves the cluster with one node) -----------------------------------
NODE_LOSS_SPEC = """\
name: nodeloss
trial_fn: noop
fixed: {target_class: obs_align, optimiser: sgd, iterations: 6}
space:
  seed: {grid: [0, 1, 2, 3, 4, 5, 6, 7]}
resources: {cpu: 1}
max_concurrent_trials: 2
failure: {max_retries: 2}
tracking: {experiment: geoadapt-nodeloss}
"""

# `geoadapt sweep run` with slow no-op trials (each report 0.5 s late), so that trials are running when the node goes
SLOW_DRIVER = f"import sys; sys.path.insert(0, {TESTS_DIR!r})\n" + """\
import functools, sys
from geoadapt import cli
from faults import FaultPlan
from geoadapt.sweep.run import runner
faults = (FaultPlan({"target_class": "obs_align"}, sys.argv[1], mode="slow", seconds=float(sys.argv[2])),)
runner.run_sweep = functools.partial(runner.run_sweep, faults=faults)
sys.exit(cli.main(sys.argv[3:]))
"""


def _trial_procs(sid: int) -> list[int]:
    return [pid for pid in _session_pids({sid})
            if (read_proc(f"/proc/{pid}/cmdline") or b"").startswith(b"ray::ImplicitFunc")]


def test_a_worker_node_lost_mid_sweep_has_its_trials_retried_elsewhere(multinode):
    """The worker node's raylet is SIGKILLed (by pid) while a trial runs on it: Tune retries the node's trials on the
    head (``failure.max_retries`` is Tune's ``max_failures``) and every trial still has exactly one FINISHED run."""
    from mlflow.tracking import MlflowClient

    cluster, uri, work = multinode["cluster"], multinode["uri"], multinode["work"]
    spec = work / "nodeloss.yaml"
    spec.write_text(NODE_LOSS_SPEC)
    sweep_dir = work / "nodeloss-runs" / "nodeloss"
    t0 = time.perf_counter()
    driver = subprocess.Popen([PY, "-c", SLOW_DRIVER, str(work / "markers"), "0.5", "sweep", "run", str(spec),
                               "--address", cluster.address, "--tracking-uri", uri, "--storage",
                               str(work / "nodeloss-runs"), "--quiet"], cwd=work, env=_env(), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while not (_trial_procs(cluster.worker_sid) and list((sweep_dir / "done").glob("*.json"))):
            assert driver.poll() is None, driver.stderr.read()[-3000:]
            assert time.monotonic() < deadline, "no trial ran on the worker node"
            time.sleep(0.2)
        raylets = [pid for pid in _session_pids({cluster.worker_sid})
                   if (read_proc(f"/proc/{pid}/cmdline") or b"").split(b"\0")[0].endswith(b"/raylet")]
        assert len(raylets) == 1
        done_at_kill = len(list((sweep_dir / "done").glob("*.json")))
        t_kill = time.perf_counter()
        os.kill(raylets[0], signal.SIGKILL)
        stdout, stderr = driver.communicate(timeout=300)
    finally:
        if driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
            driver.communicate()
    sys.stderr.write(f"\nnode loss: raylet killed at {t_kill - t0:.1f} s ({done_at_kill}/8 trials done), sweep "
                     f"{time.perf_counter() - t0:.1f} s, rc {driver.returncode}\n")
    assert driver.returncode == 0, stderr[-4000:]
    outcome = json.loads(stdout.strip().splitlines()[-1])
    assert outcome["trials"] == 8 and outcome["finished"] == 8 and outcome["failed"] == 0
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("geoadapt-nodeloss")
    runs = client.search_runs([exp.experiment_id], "tags.`geoadapt.role` = 'trial'")
    assert len(runs) == 8 and len({r.data.tags["geoadapt.trial_key"] for r in runs}) == 8
    assert all(r.info.status == "FINISHED" for r in runs)
    assert any(int(r.data.tags["geoadapt.retries"]) >= 1 for r in runs)  # the lost node's trial ran again
    for run in runs:
        steps = {m.step for m in client.get_metric_history(run.info.run_id, "train/loss")}
        assert steps == set(range(6)), steps
