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

The clusters are :class:`geoadapt.bench.local_cluster.LocalCluster`'s (how their nodes start and stop).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from geoadapt.bench.local_cluster import CpuWatch, LocalCluster, cluster_env
from geoadapt.commands._args import positive_int
from geoadapt.errors import UsageError

BAR = 1.7
EXPERIMENT = "bench-scaling"
#: target class x optimiser pairs of the built-in sweep
PAIRS = {"target_class": ["obs_align", "hard_switch"], "optimiser": ["cem", "sgd"]}
NOTE = ("two 1-CPU nodes on one machine: on 2 cores they take both, and the driver, Ray's GCS and raylets and the "
        "MLflow writes (and any other load, see loadavg) share them with the trials, so the ratio is a lower bound "
        "of what two machines give")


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



def _drive(cluster: LocalCluster, spec_text: str, uri: str, timeout: float) -> tuple[dict, float, float]:
    """``geoadapt sweep run`` against the cluster, as a user runs it; its outcome, wall time and CPU time."""
    work = cluster.root / "work"
    work.mkdir()
    spec = work / "scaling.yaml"
    spec.write_text(spec_text)
    cmd = [sys.executable, "-m", "geoadapt.cli", "sweep", "run", str(spec), "--address", cluster.address,
           "--tracking-uri", uri, "--storage", str(work / "sweeps"), "--quiet"]
    start, before = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    driver = subprocess.Popen(cmd, cwd=work, env=cluster_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, start_new_session=True)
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
