"""``geoadapt bench tracking``: how fast an MLflow store takes what a sweep writes, per trial run.

For each ``--uri`` (default: a fresh SQLite store in a temporary directory; a ``postgresql+psycopg://`` URI or an
``http://`` server are measured the same way), it creates the store's experiment (``store_init_s``: on a fresh
SQLite file that is the schema's creation), then ``--runs`` trial-shaped runs, each with ``--params`` params, ``--rows``
per-iteration metric rows (three metrics a row, like an optimiser's ``train/*``) and one artifact of ``--artifact-kb``
KiB, and reports per mode:

* ``metrics_one_by_one``: a ``log_metric`` call per value (one insert and one round trip each);
* ``metrics_batched``: the same values through ``log_batch``, 1,000 a call (MLflow's limit per call);
* ``runs``: creating, tagging, logging params and ending a run, in runs/s;
* ``artifacts``: ``log_artifact`` throughput to the experiment's artifact store, in MiB/s.

Rates are values (or runs, MiB) per second of wall time on this machine: compare stores within one run.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from geoadapt.commands._args import positive_int
from geoadapt.mlflow.tags import ROLE, Role

METRICS_PER_ROW = ("train/loss", "train/lr", "train/grad_norm")
BATCH_LIMIT = 1000  # MLflow's most metrics per log_batch call


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--uri", action="append", metavar="URI",
                   help="a tracking store to measure (repeat for several; default: a fresh SQLite store)")
    p.add_argument("--runs", type=positive_int, default=10, help="trial runs per store (default 10)")
    p.add_argument("--params", type=positive_int, default=40, help="params per run (default 40)")
    p.add_argument("--rows", type=positive_int, default=300, help="per-iteration metric rows per run (default 300)")
    p.add_argument("--artifact-kb", type=positive_int, default=256, help="artifact size per run in KiB (default 256)")


def _rate(count: float, seconds: float) -> float:
    return count / seconds if seconds > 0 else float("inf")


def _redacted(uri: str) -> str:
    """``uri`` without its user and password (a database URI may carry them)."""
    scheme, sep, rest = uri.partition("://")
    return f"{scheme}{sep}{rest.rsplit('@', 1)[-1]}" if sep and "@" in rest.split("/", 1)[0] else uri


def measure_store(uri: str, runs: int, params: int, rows: int, artifact_kb: int, scratch: Path) -> dict[str, Any]:
    """Write ``runs`` trial-shaped runs to ``uri``; the time of each kind of write and its rate."""
    from geoadapt.mlflow.runs import Metric, MlflowClient, Param

    start = time.perf_counter()
    client = MlflowClient(uri)
    # a store that is not a server keeps its artifacts beside the scratch files (MLflow's default is ./mlruns)
    location = None if uri.startswith(("http://", "https://")) else (scratch / "artifacts").as_uri()
    experiment = client.create_experiment(f"bench-tracking-{os.getpid()}-{time.time_ns()}",
                                          artifact_location=location)
    store_init_s = time.perf_counter() - start
    artifact = scratch / "adapter.bin"
    artifact.write_bytes(os.urandom(artifact_kb * 1024))
    spent = {"runs": 0.0, "one_by_one": 0.0, "batched": 0.0, "artifacts": 0.0}
    values = rows * len(METRICS_PER_ROW)
    one_by_one_runs = max(1, runs // 5)  # the slow path is measured on fewer runs
    for i in range(runs):
        t0 = time.perf_counter()
        run = client.create_run(experiment, tags={ROLE: Role.TRIAL}, run_name=f"trial-{i}")
        run_id = run.info.run_id
        client.log_batch(run_id, params=[Param(f"param_{k}", str(k)) for k in range(params)])
        t1 = time.perf_counter()
        now = int(time.time() * 1000)
        metrics = [Metric(name, float(step), now, step) for step in range(rows) for name in METRICS_PER_ROW]
        for chunk in range(0, len(metrics), BATCH_LIMIT):
            client.log_batch(run_id, metrics=metrics[chunk:chunk + BATCH_LIMIT])
        t2 = time.perf_counter()
        if i < one_by_one_runs:
            for m in metrics:
                client.log_metric(run_id, f"{m.key}_single", m.value, m.timestamp, m.step)
        t3 = time.perf_counter()
        client.log_artifact(run_id, str(artifact))
        t4 = time.perf_counter()
        client.set_terminated(run_id, "FINISHED")
        t5 = time.perf_counter()
        spent["runs"] += (t1 - t0) + (t5 - t4)
        spent["batched"] += t2 - t1
        spent["one_by_one"] += t3 - t2
        spent["artifacts"] += t4 - t3
    return {
        "uri": _redacted(uri),
        "store_init_s": store_init_s,
        "runs": {"count": runs, "params_each": params, "runs_per_s": _rate(runs, spent["runs"])},
        "metrics_batched": {"values": values * runs, "values_per_s": _rate(values * runs, spent["batched"]),
                            "per_run_s": spent["batched"] / runs},
        "metrics_one_by_one": {"values": values * one_by_one_runs,
                               "values_per_s": _rate(values * one_by_one_runs, spent["one_by_one"]),
                               "per_run_s": spent["one_by_one"] / one_by_one_runs},
        "artifacts": {"kib_each": artifact_kb, "mib_per_s": _rate(runs * artifact_kb / 1024, spent["artifacts"])},
    }


def run(args: argparse.Namespace) -> dict:
    with tempfile.TemporaryDirectory(prefix="geoadapt-bench-tracking-") as tmp:
        root = Path(tmp)
        uris = args.uri or [f"sqlite:///{root / 'mlflow.db'}"]
        stores = [measure_store(uri, args.runs, args.params, args.rows, args.artifact_kb, root) for uri in uris]
    for store in stores:
        store["batched_over_one_by_one"] = (store["metrics_batched"]["values_per_s"]
                                            / store["metrics_one_by_one"]["values_per_s"])
    return {"metrics_per_row": list(METRICS_PER_ROW), "stores": stores}
