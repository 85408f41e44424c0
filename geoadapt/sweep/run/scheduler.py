"""The sweep's trial scheduler when no early stopping is asked for: Tune's first-in, first-out order, found without
walking every finished trial.

Tune's ``FIFOScheduler`` looks for the next trial to run from the first trial of the experiment on every pass of
its event loop, so a sweep's driver does work in proportion to the trials already finished, over and over: a cost
per trial that grows with the sweep (``geoadapt bench sweep --trials 256 2048``). Finished trials (TERMINATED,
ERROR) stay finished while the driver runs, so :class:`FifoScheduler` starts its search past them.

Both schedulers a sweep uses (:class:`GatedFifo`, and :class:`GatedAsha` for early stopping) sit behind a
:class:`Gate` that ``sweep stop --graceful`` closes: no trial starts after it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ray.tune.experiment import Trial
from ray.tune.schedulers import ASHAScheduler, FIFOScheduler

from geoadapt.sweep.tracking.driver import STOP_FILE, stop_request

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


class Gate:
    """A scheduler's gate for ``sweep stop --graceful``: once the sweep's stop request (``stop.json`` in its
    directory, :func:`geoadapt.sweep.tracking.driver.stop_request`) asks for a graceful stop, the scheduler starts
    no trial, and the running ones go on to their end. Only the directory is pickled with the scheduler, so a
    restored sweep's scheduler reads the request of the driver that resumes it."""

    def __init__(self, sweep_dir: str | None = None) -> None:
        self.sweep_dir = sweep_dir
        self._seen: tuple[float, bool] = (-1.0, False)  # (the request file's mtime, graceful)

    def closed(self) -> bool:
        if self.sweep_dir is None:
            return False
        path = Path(self.sweep_dir) / STOP_FILE
        try:
            mtime = path.stat().st_mtime
        except OSError:
            return False
        if mtime != self._seen[0]:
            request = stop_request(self.sweep_dir)
            self._seen = (mtime, request is not None and request.get("mode") == "graceful")
        return self._seen[1]


class GatedFifo(FifoScheduler):
    """:class:`FifoScheduler` behind a :class:`Gate`."""

    def __init__(self, sweep_dir: str | None = None) -> None:
        super().__init__()
        self.gate = Gate(sweep_dir)

    def choose_trial_to_run(self, tune_controller: Any) -> Trial | None:
        return None if self.gate.closed() else super().choose_trial_to_run(tune_controller)


class GatedAsha(ASHAScheduler):
    """Tune's ``ASHAScheduler`` behind a :class:`Gate` (early stopping)."""

    def __init__(self, sweep_dir: str | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.gate = Gate(sweep_dir)

    def choose_trial_to_run(self, tune_controller: Any) -> Trial | None:
        return None if self.gate.closed() else super().choose_trial_to_run(tune_controller)
