"""The tests' deliberate faults (:class:`FaultPlan`), handed to sweeps as ``run_sweep(..., faults=...)``: the
production code knows only the :class:`~geoadapt.sweep.run.group.Fault` protocol, and ships no fault of its own.

The Ray workers that run the trials cannot import this module (it is not part of the package), so it is pickled
by value: a fault travels whole with the sweep's context.

A subprocess driver puts this directory on its ``sys.path`` first (``sys.path.insert(0, TESTS_DIR)``)."""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import ray.cloudpickle

TESTS_DIR = str(Path(__file__).resolve().parent)


@dataclass(frozen=True)
class FaultPlan:
    """Deliberate faults for tests and drills: a trial whose config matches ``match`` fails ``times`` times (per
    key) after ``after_reports`` per-iteration reports, by raising (``raise``) or by its worker process dying
    (``exit``); ``nan`` makes it diverge instead (NaN losses and scores, ``diverged`` in its info, as
    ``run_trial`` reports a diverged fit), and ``slow`` makes each of its reports take ``seconds`` longer (a trial
    that lasts, for drills of faults elsewhere while trials run). ``marker_dir`` counts the failures so far."""

    match: dict[str, Any]
    marker_dir: str
    mode: str = "raise"
    after_reports: int = 1
    times: int = 1
    seconds: float = 0.0  # the delay of a ``slow`` trial's every report

    @property
    def diverges(self) -> bool:
        return self.mode == "nan"

    def applies(self, cfg: dict[str, Any]) -> bool:
        return all(cfg.get(k) == v for k, v in self.match.items())

    def fire(self, key: str) -> None:
        if self.mode == "nan":
            return
        if self.mode == "slow":
            time.sleep(self.seconds)
            return
        marker = Path(self.marker_dir) / f"{key}.{self.mode}.failed"
        count = int(marker.read_text()) if marker.exists() else 0
        if count >= self.times:
            return
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text(str(count + 1))
        if self.mode == "exit":
            os._exit(17)
        raise RuntimeError(f"injected fault in trial {key}")


ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
