"""``geoadapt bench env`` and ``bench cem`` on tiny runs: the JSON they print has every figure the issues name, the
figures agree with what the benchmarked code gives when rerun here, and the timings fit in the run's wall time."""

import json
import math
import subprocess
import sys
import time

import pytest

from geoadapt.bench.env import expert_success
from geoadapt.envs import PHYSICS_HZ, CarGoalEnv
from geoadapt.tasks import BASE_GOALS, TARGET_GOAL

pytestmark = pytest.mark.smoke

TIMINGS = {"single_class": 1, "single_make": 1, "vector_16": 16, "vector_64": 64, "vector_256": 256}  # cars stepped


def bench(*args: str) -> tuple[dict, float]:
    """The bench's JSON and the wall time of the whole command (Python start-up and imports included)."""
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "geoadapt.cli", "bench", *args, "--json"], capture_output=True,
                          text=True, timeout=300)
    wall = time.perf_counter() - start
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1, proc.stdout  # one JSON object on stdout
    return json.loads(lines[0]), wall


def test_bench_env_reports_the_env_it_timed_and_the_experts_own_success():
    steps, vector_steps, episodes = 300, 5, 8
    result, wall = bench("env", "--steps", str(steps), "--vector-steps", str(vector_steps), "--episodes",
                         str(episodes))
    assert set(result) == {"task", "frame_skip", "physics_hz", *TIMINGS, "expert_success_rate"}
    assert result["task"] == "cargoal"
    # the documented rates (docs/method.md, CarGoal): 50 Hz physics, 4 physics steps per env step, 12.5 Hz decisions
    assert result["frame_skip"] == 4 and result["physics_hz"] == 50 == PHYSICS_HZ
    assert CarGoalEnv.metadata["render_fps"] * result["frame_skip"] == result["physics_hz"]
    timed = 0.0
    for key, cars in TIMINGS.items():
        assert set(result[key]) == {"env_steps_per_s", "physics_steps_per_s"}, key
        rate = result[key]["env_steps_per_s"]
        assert math.isfinite(rate) and rate > 0, key
        timed += (steps if cars == 1 else vector_steps * cars) / rate  # the seconds this timing says it took
    assert timed < wall, (timed, wall)  # rates cannot claim more steps than the run had time for
    # one entry per default goal, each the expert's success rerun here on the same episodes (seeded)
    goals = {tuple(float(v) for v in k.split(",")): rate for k, rate in result["expert_success_rate"].items()}
    assert len(goals) == 4
    for goal in (*BASE_GOALS, TARGET_GOAL):
        (key,) = [g for g in goals if math.dist(g, goal) < 1e-3]
        assert goals[key] == expert_success(goal, episodes=episodes, seed=0), goal


def test_bench_cem_batched_equals_loop_and_its_timings_are_real():
    population, minibatch, repeats = 16, 32, 1
    result, wall = bench("cem", "--population", str(population), "--demo-timesteps", "200", "--minibatch",
                         str(minibatch), "--repeats", str(repeats))
    assert set(result) == {"population", "rows_per_member", "threads", "classes", "speedup_min", "same_numbers"}
    assert (result["population"], result["rows_per_member"], result["threads"]) == (population, minibatch, 1)
    # the adapters benchmarked are the real ones: their parameter counts by hand (obs 8, action 3, features 64)
    counts = {"obs_align": 8 * 8 + 8, "action_align": 3 * 3 + 3, "action_realign": 3 * 64 + 3,
              "residual": 8 * 32 + 32 + 32 * 3 + 3, "soft_switch": 8 * 32 + 32 + 32 * 3 + 3}
    assert {n: r["params_per_member"] for n, r in result["classes"].items()} == counts
    timed = 0.0
    for name, r in result["classes"].items():
        assert r["same_numbers"] is True and 0.0 <= r["max_abs_diff"] <= 1e-4, name  # batched == loop, per member
        assert min(r["batched_s"], r["loop_s"], r["one_pass_s"]) > 0, name
        timed += (repeats + 1) * (r["batched_s"] + r["loop_s"] + r["one_pass_s"])  # warm-up + repeats, each >= best
    assert result["same_numbers"] is True
    assert timed < wall, (timed, wall)
