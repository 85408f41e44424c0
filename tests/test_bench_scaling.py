"""``geoadapt bench scaling`` on a reduced sweep: 4 tiny real trials on a one-node and on a two-node loopback
cluster, through the CLI as a user runs it (~2.5 minutes on 2 shared cores).

What is checked: the JSON's shape; every trial finished on each cluster; on the one-node cluster all trials ran on
its one node, on the two-node cluster both nodes ran trials (each trial's process matched to the node the
cluster's GCS places it on), with as many concurrent trials as nodes; the trials did real work; and no process of
the bench's clusters is left running afterwards. A bad argument stops with one line and exit 2 before any cluster
starts.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--trials", "4", "--demos", "100", "--eval-episodes", "4", "--iterations", "2"]


def _bench(*extra: str, timeout: float = 900) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "MLFLOW_TRACKING_URI")}
    env.update(PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    return subprocess.run([sys.executable, "-m", "geoadapt.cli", "bench", "scaling", "--json", *extra], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=timeout)


def _left_running(marker: str) -> list[int]:
    pids = []
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                cmdline = Path(f"/proc/{name}/cmdline").read_bytes()
            except OSError:
                continue
            if marker.encode() in cmdline:
                pids.append(int(name))
    return pids


@pytest.fixture(scope="module")
def outcome() -> dict:
    proc = _bench(*TINY)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_json_shape(outcome):
    assert {"one_node", "two_nodes", "ratio", "ratio_trial_phase", "bar", "meets_bar", "note", "cpu_count"} <= set(
        outcome)
    assert outcome["bar"] == 1.7 and isinstance(outcome["meets_bar"], bool)
    for key in ("one_node", "two_nodes"):
        c = outcome[key]
        for field in ("wall_s", "trial_phase_s", "startup_s", "cluster_start_s", "trials_per_minute",
                      "trials_per_minute_trial_phase", "trial_work_s", "driver_cpu_s", "nodes_cpu_s", "cores_busy"):
            assert isinstance(c[field], float) and c[field] > 0, (key, field, c[field])
        assert len(c["loadavg_before"]) == 3 and len(c["loadavg_after"]) == 3
    assert outcome["ratio"] > 0


@pytest.mark.parametrize("key, nodes", [("one_node", 1), ("two_nodes", 2)])
def test_each_cluster_ran_every_trial_on_its_nodes(outcome, key, nodes):
    c = outcome[key]
    assert c["nodes"] == nodes and c["nodes_alive"] == nodes and c["cpus"] == nodes
    assert c["max_concurrent_trials"] == nodes
    assert c["trials"] == 4 and c["finished"] == 4 and c["failed"] == 0
    per_node = c["trials_per_node"]
    assert "unplaced" not in per_node, per_node
    assert len(per_node) == nodes and c["nodes_used"] == nodes, per_node
    assert sum(per_node.values()) == 4 and min(per_node.values()) >= 1, per_node
    # real run_trial work, not the noop trial: a fitted adapter was evaluated
    assert c["best"] is not None and c["best"]["metric"] == "eval/success_rate"
    assert c["trial_work_s"] > 1.0
    assert c["nodes_cpu_s"] > 1.0  # the nodes' processes computed (trials and rollouts), not only the driver


def test_two_node_cluster_is_another_cluster(outcome):
    one, two = outcome["one_node"]["trials_per_node"], outcome["two_nodes"]["trials_per_node"]
    assert not set(one) & set(two)  # a fresh cluster per measurement, no node shared


def test_nothing_left_running(outcome):
    assert not Path(outcome["root"]).exists()
    assert _left_running(outcome["root"]) == []


@pytest.mark.parametrize("args, message", [
    (["--trials", "6"], "--trials: must be a multiple of 8"),
    (["--demos", "100,x"], "--demos:"),
    (["--spec", "/nonexistent/scaling.yaml"], "spec file not found"),
])
def test_bad_input_stops_before_any_cluster(args, message):
    proc = _bench(*args, timeout=120)
    _one_line_error(proc, message)


def test_bad_spec_names_the_field(tmp_path):
    spec = tmp_path / "scaling.yaml"
    spec.write_text("name: s\nfixed: {eval_episodes: 4}\nspace:\n  optimiser: {grid: [cem]}\nbogus: 1\n")
    _one_line_error(_bench("--spec", str(spec), timeout=120), "bogus")


def _one_line_error(proc: subprocess.CompletedProcess, message: str) -> None:
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
