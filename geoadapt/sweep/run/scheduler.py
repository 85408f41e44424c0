"""The sweep's trial scheduler when no early stopping is asked for: Tune's first-in, first-out order, found without
walking every finished trial.

Tune's ``FIFOScheduler`` looks for the next trial to run from the first trial of the experiment on every pass of
its event loop, so a sweep's driver does work in proportion to the trials already finished, over and over: a cost
per trial that grows with the sweep (``geoadapt bench sweep --trials 256 2048``). Finished trials (TERMINATED,
ERROR) stay finished while the driver runs, so :class:`FifoScheduler` starts its search past them.
"""

from __future__ import annotations

from typing import Any

from ray.tune.experiment import Trial
from ray.tune.schedulers import FIFOScheduler

_FINISHED = (Trial.TERMINATED, Trial.ERROR)


class FifoScheduler(FIFOScheduler):
    """``FIFOScheduler``'s choice (the first PENDING trial, else the first PAUSED one), searched from the first
    trial not finished yet. The position is not saved with the scheduler: a resumed sweep (where Tune may set
    errored trials pending again) searches from its first trial."""

    def __init__(self) -> None:
        super().__init__()
        self._finished = 0  # every trial before this index is finished

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_finished": 0}

    def choose_trial_to_run(self, tune_controller: Any) -> Trial | None:
        trials = tune_controller.get_trials()
        start = self._finished if self._finished <= len(trials) else 0
        while start < len(trials) and trials[start].status in _FINISHED:
            start += 1
        self._finished = start
        for status in (Trial.PENDING, Trial.PAUSED):
            for index in range(start, len(trials)):
                if trials[index].status == status:
                    return trials[index]
        return None
