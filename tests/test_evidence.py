"""State evidence and the states prior (geoadapt/evidence.py, geoadapt/adapters/rigid.py) on hand-made paths: the
exact rigid motion is found, its evidence beats a turned one, the demo's end is carried onto the base's, and a task
that does not declare goal_reaching is refused in one line."""

from __future__ import annotations

import math

import numpy as np
import pydantic
import pytest
import torch

from geoadapt.adapters.obs_align import ObsAlign
from geoadapt.adapters.rigid import fit_states_prior, rigid_affine
from geoadapt.evidence import Reference, StateEvidence, demo_ends, simulate_reference
from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
from geoadapt.tasks import get_task
from geoadapt.tasks.cargoal import CarGoal

pytestmark = pytest.mark.exact

GEOMETRY = CarGoal.geometry  # x, y | cos, sin | vx, vy | yaw rate, steer


def _straight_path(goal: tuple[float, float], start=(0.0, 0.0), n: int = 60, speed: float = 8.0) -> np.ndarray:
    """A car driving straight from ``start`` to ``goal`` at ``speed``, heading along the way: ``[n, 8]``."""
    start, goal = np.asarray(start), np.asarray(goal)
    direction = (goal - start) / np.linalg.norm(goal - start)
    s = np.linspace(0.0, 1.0, n)[:, None]
    pos = start + s * (goal - start)
    rows = np.zeros((n, 8), np.float32)
    rows[:, 0:2], rows[:, 2:4], rows[:, 4:6] = pos, direction, direction * speed
    return rows


def _reference(goal: tuple[float, float]) -> Reference:
    """A base's episodes: straight paths to ``goal`` from starts spread about the origin."""
    rng = np.random.default_rng(0)
    paths = [_straight_path(goal, start=tuple(rng.uniform(-3, 3, 2))) for _ in range(16)]
    return Reference(np.concatenate(paths), np.stack([p[-1] for p in paths]), 16, 16 * 60,
                     np.stack([p[-2] for p in paths]), tuple(goal))


def _evidence(demo: np.ndarray, base_goal=(30.0, 0.0)) -> StateEvidence:
    return StateEvidence(demo, (demo[-1:], demo[-2:-1]), _reference(base_goal), GEOMETRY.positions[0],
                         GEOMETRY.length_scale)


def test_the_exact_rigid_motion_scores_best_and_carries_the_end():
    target = (30 * math.cos(math.pi / 4), 30 * math.sin(math.pi / 4))
    evidence = _evidence(_straight_path(target))
    thetas = torch.tensor([-math.pi / 4, -math.pi / 4 + math.radians(15), 0.0])
    a, b = rigid_affine(torch.stack([thetas, torch.zeros(3), torch.zeros(3)], 1), 8, GEOMETRY)
    path, end = evidence.scores(a, b)
    assert end[0] < 1e-3 and path[0] < 0.05  # the exact motion: the demo's end lands on the base's
    assert (path + end)[0] < (path + end)[1] < (path + end)[2]  # turned 15 degrees: worse; not turned: worst


def test_the_states_prior_finds_the_rotation_and_the_shift():
    """Demo to the 45-degree goal, base trained for (30, 0): the prior maps the demo into the base's frame with a
    -45 degree rotation. The base's starts spread over a 3 m disc, so one demo start fixes the angle about the
    demo's end to within atan(3 / 30), about 6 degrees; the end itself is carried exactly."""
    target = (30 * math.cos(math.pi / 4), 30 * math.sin(math.pi / 4))
    adapter = ObsAlign(GaussianMLPPolicy(PolicyConfig.of_task(CarGoal)))
    prior = fit_states_prior(adapter, _evidence(_straight_path(target)), GEOMETRY)
    assert math.degrees(prior.theta) == pytest.approx(-45.0, abs=6.5)
    assert np.hypot(*prior.shift) < 30 * math.radians(6.5)
    a, b = adapter.observation_map()
    end = a @ torch.tensor(_straight_path(target)[-1]) + b
    np.testing.assert_allclose(end[:2].numpy(), [30.0, 0.0], atol=0.6)  # carried onto the base's end


def test_without_a_rotation_the_prior_is_the_shift_between_the_ends():
    """A task whose actions rotate with the frame (obs_align cannot turn them back): only the translation."""
    from geoadapt.tasks.base import Geometry

    shift_only = Geometry(positions=((0, 1),), planar_vectors=((2, 3), (4, 5)), action_vectors=((0, 1),))
    demo = _straight_path((10.0, 5.0), start=(-20.0, 5.0))
    prior = fit_states_prior(ObsAlign(GaussianMLPPolicy(PolicyConfig.of_task(CarGoal))), _evidence(demo), shift_only)
    assert prior.theta == 0.0
    np.testing.assert_allclose(prior.shift, np.array([30.0, 0.0]) - np.array([10.0, 5.0]), atol=1e-4)


def test_identity_evidence_ranks_the_base_of_the_demo_goal_first():
    """On a base's own goal, nothing shifted: the demo's states look like that base's episodes, not another's."""
    demo = _straight_path((0.0, 30.0))
    own = _evidence(demo, base_goal=(0.0, 30.0)).score_of(None, None)
    other = _evidence(demo, base_goal=(-30.0, 0.0)).score_of(None, None)
    assert own["end"] < 0.1 and own["score"] < other["score"] / 10


def test_a_goal_is_estimated_from_where_an_episode_ended_and_how_it_moved():
    from geoadapt.evidence import goal_estimates

    ends, before = torch.tensor([[10.0, 0.0], [0.0, 5.0]]), torch.tensor([[9.0, 0.0], [0.0, 5.0]])
    np.testing.assert_allclose(goal_estimates(ends, before, 2.5).numpy(), [[12.5, 0.0], [0.0, 5.0]])


def test_demo_ends_are_the_terminated_rows():
    demos = pytest.importorskip("geoadapt.demos").generate_demos((30.0, 0.0), None, 3, episodes=2)
    ends, before = demo_ends(demos)
    assert len(ends) == 2 and len(before) == 2
    assert np.all(np.hypot(ends[:, 0] - 30.0, ends[:, 1]) <= 2.5 + 1e-4)  # both inside the goal region


def test_a_reference_simulation_keeps_the_successful_episodes_only():
    task = get_task("cargoal")
    still = GaussianMLPPolicy(PolicyConfig.of_task(task))  # an untrained policy: it reaches no goal
    with torch.no_grad():
        still.mean_head.weight.zero_()
        still.mean_head.bias.copy_(torch.tensor([0.0, -5.0, 5.0]))  # no gas, full brake: it stands still
    ref = simulate_reference(task, still, (30.0, 0.0), episodes=2, seed=0)
    assert len(ref.ends) == 0 and ref.success_rate == 0.0 and ref.episodes == 2
    evidence = StateEvidence(np.zeros((3, 8), np.float32), (np.zeros((1, 8), np.float32),) * 2, ref, (0, 1), 3.0)
    assert not evidence.usable and not evidence.has_ends  # no prior from it, and it scores worst
    assert evidence.score_of(None, None)["score"] == math.inf


def test_a_task_that_does_not_declare_goal_reaching_is_refused_in_one_line():
    from geoadapt.trial import TrialConfig

    class Wanderer(CarGoal):
        name = "wanderer_test"
        goal_reaching = False

    import geoadapt.tasks.base as base

    base._INSTANCES["wanderer_test"] = Wanderer()
    try:
        with pytest.raises(pydantic.ValidationError) as info:
            TrialConfig(target_class="obs_align", optimiser="cem", task="wanderer_test")
        (err,) = info.value.errors()
        assert "needs a goal-reaching task" in err["msg"] and "wanderer_test" in err["msg"]
        assert "\n" not in err["msg"]
        ok = TrialConfig(target_class="obs_align", optimiser="cem", task="wanderer_test", prior="rigid",
                         selection="train")
        assert ok.class_fields().prior == "rigid"
    finally:
        base._INSTANCES.pop("wanderer_test", None)
