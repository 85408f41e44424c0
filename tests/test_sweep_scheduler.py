"""The sweep's FIFO scheduler makes Tune's FIFO choice without walking the finished trials
(geoadapt.sweep.run.scheduler)."""

from __future__ import annotations

import pickle
from dataclasses import dataclass

import numpy as np
import pytest
from ray.tune.experiment import Trial
from ray.tune.schedulers import FIFOScheduler

from geoadapt.sweep.run.scheduler import FifoScheduler

pytestmark = pytest.mark.exact

STATUSES = (Trial.PENDING, Trial.RUNNING, Trial.PAUSED, Trial.TERMINATED, Trial.ERROR)


@dataclass
class FakeTrial:
    status: str


class FakeController:
    def __init__(self, trials: list[FakeTrial]) -> None:
        self.trials = trials

    def get_trials(self) -> list[FakeTrial]:
        return self.trials


def test_it_chooses_as_tunes_fifo_scheduler_while_trials_finish_and_arrive():
    rng = np.random.default_rng(0)
    ours, tunes = FifoScheduler(), FIFOScheduler()
    trials: list[FakeTrial] = []
    controller = FakeController(trials)
    for _ in range(2000):
        if rng.random() < 0.3:
            trials.append(FakeTrial(str(rng.choice([Trial.PENDING, Trial.PAUSED]))))
        unfinished = [t for t in trials if t.status not in (Trial.TERMINATED, Trial.ERROR)]
        if unfinished and rng.random() < 0.5:  # a trial moves on; finished trials stay finished
            unfinished[int(rng.integers(len(unfinished)))].status = str(rng.choice(STATUSES))
        assert ours.choose_trial_to_run(controller) is tunes.choose_trial_to_run(controller)
    assert ours._finished > 0


def test_a_restored_scheduler_searches_from_the_first_trial():
    trials = [FakeTrial(Trial.TERMINATED), FakeTrial(Trial.ERROR), FakeTrial(Trial.PENDING)]
    scheduler = FifoScheduler()
    assert scheduler.choose_trial_to_run(FakeController(trials)) is trials[2]
    restored = pickle.loads(pickle.dumps(scheduler))
    trials[1].status = Trial.PENDING  # a resumed sweep retries its errored trial
    assert restored.choose_trial_to_run(FakeController(trials)) is trials[1]
    assert scheduler.choose_trial_to_run(FakeController(trials[:1])) is None  # fewer trials than the position
