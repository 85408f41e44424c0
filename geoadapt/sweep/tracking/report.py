"""What a trial tells the driver: :class:`TrialReport`, one per ``tune.report``.

Tune's result dict carries scalars cleanly, so a report travels as one: its metrics at the top level (where the
searcher and the scheduler read the sweep's metric), and the rest under a few reserved keys. The encoding and
the decoding live here alone: the trainable calls :meth:`TrialReport.to_tune`, the tracking callback
:meth:`TrialReport.from_tune`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

_DONE, _REPLAYED, _INFO, _ROWS, _FINALS, _STEP, _MARK, _EARLIER = (
    "trial_done", "trial_replayed", "trial_info", "seed_rows", "seed_finals", "step", "trial_checkpoint",
    "earlier_rows")
_RESERVED = {_DONE, _REPLAYED, _INFO, _ROWS, _FINALS, _STEP, _MARK, _EARLIER}


def is_metric(key: str, value: Any) -> bool:
    """A namespaced numeric metric (``eval/...``, ``train/...``), not one of Tune's own fields."""
    return ("/" in key and key not in _RESERVED and not key.startswith("config/")
            and isinstance(value, int | float))


@dataclass(frozen=True)
class TrialReport:
    """``metrics`` at iteration ``step``; ``done``: the trial's final metrics (``info``: ``run_trial``'s info);
    ``replayed``: a finished trial's result reported again after a resume (nothing was rerun); ``seeds``: a seed
    group's per-seed metrics by seed index, this iteration's rows or, when ``done``, each seed's finals;
    ``checkpoint_only``: carries a checkpoint (a seed group's finished seeds), not an iteration's row, so nothing of
    it is logged as a metric at ``step`` (whose row may not have been reported yet); ``earlier``: the iteration
    rows before this one that were not reported on their own (:class:`geoadapt.sweep.run.trainable.Coalesced`), in
    order, each its own step, metrics and seeds."""

    step: int
    metrics: dict[str, float]
    done: bool = False
    replayed: bool = False
    info: dict[str, Any] | None = None
    seeds: dict[str, dict[str, float]] | None = None
    checkpoint_only: bool = False
    earlier: tuple[TrialReport, ...] = ()

    def rows(self) -> tuple[TrialReport, ...]:
        """Every iteration row this report carries, in order: the earlier ones, then its own."""
        return (*self.earlier, self)

    def to_tune(self) -> dict[str, Any]:
        out: dict[str, Any] = {**self.metrics, _STEP: self.step}
        if self.done:
            out[_DONE] = 1
        if self.replayed:
            out[_REPLAYED] = 1
        if self.checkpoint_only:
            out[_MARK] = 1
        if self.info is not None:
            out[_INFO] = json.dumps(self.info, default=str)
        if self.seeds is not None:
            out[_FINALS if self.done else _ROWS] = json.dumps(self.seeds)
        if self.earlier:
            out[_EARLIER] = json.dumps([[r.step, r.metrics, r.seeds] for r in self.earlier])
        return out

    @classmethod
    def from_tune(cls, result: dict[str, Any]) -> TrialReport:
        seeds = result.get(_FINALS) or result.get(_ROWS)
        return cls(step=int(result.get(_STEP, result.get("training_iteration", 0))),
                   metrics={k: float(v) for k, v in result.items() if is_metric(k, v)},
                   done=bool(result.get(_DONE)), replayed=bool(result.get(_REPLAYED)),
                   info=json.loads(result[_INFO]) if result.get(_INFO) else None,
                   seeds=json.loads(seeds) if seeds else None, checkpoint_only=bool(result.get(_MARK)),
                   earlier=tuple(cls(step=int(step), metrics=metrics, seeds=rows)
                                 for step, metrics, rows in json.loads(result.get(_EARLIER) or "[]")))
