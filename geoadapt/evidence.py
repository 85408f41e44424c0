"""What the demonstrations show about states: where the robot goes, held against where each base goes.

A base policy trained for goal g drives, from the task's start distribution, along its own paths and ends, at
success, in g's goal region. Under the right alignment T the demo's states, mapped into the base's frame, look like
those episodes: its path runs where the base's paths run, and its end at success lies where the base's episodes
end. This module measures that, with no target data:

* :func:`reference_episodes` simulates a base on its own goal (the base task, the task's nominal env, a fixed
  seed), deterministic, and keeps the states of its successful episodes and their end states. It is built once per
  base and cached, content-addressed, like a demo set (base-task steps, not target interaction: they are not part
  of a trial's ``data/env_steps``, as the bases' own training steps are not).
* :class:`StateEvidence` scores an affine observation map (A, b) against one base's reference: ``end``, the
  squared distance of the mapped demo's goal estimate from the base's goal, in units of the spread of the base's
  own estimates about it; and ``path``, the mean over demo states of the squared distance (per dimension, in units
  of the reference states' std) to the nearest reference state. ``score = path + end``; lower is more like the base.

Where an episode ends is the edge of the success region, reached from wherever it came: a car stops counting
2.5 m short of the goal, the arm's hand 5 cm short. So the goal an episode shows is its end moved on, along its
last step's direction, by how far short of their own goal the base's episodes end (:attr:`StateEvidence.reach`,
measured on the reference, whose goal the store records). Anchoring both sides on goals, not on raw ends, keeps a
bang-bang base and a proportional expert, which stop at different depths inside the region, from biasing the
shift by up to the region's radius (on the arm: 3-6 cm of a 5 cm region).

What it assumes of a task (:attr:`geoadapt.tasks.Task.goal_reaching`): success is a place the robot reaches, the
episode terminates there, and the start distribution is the same for every goal. A task that does not declare it
is refused (:func:`goal_reaching_reason`).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from geoadapt.cache import ArtifactCache
from geoadapt.demos import Demos
from geoadapt.rollout import Rollout
from geoadapt.tasks import Task

#: Episodes of a base's reference simulation, and their seed (the base task's own starts, not the evaluation's).
REFERENCE_EPISODES, REFERENCE_SEED = 32, 20_000
#: At most this many reference states and demo states enter the nearest-neighbour distance (a fixed subsample).
MAX_REFERENCE_STATES, MAX_DEMO_STATES = 2048, 512


def goal_reaching_reason(task: Task, what: str) -> str | None:
    """Why ``what`` cannot use the state evidence on ``task``, in one line (None: it can)."""
    if getattr(task, "goal_reaching", False):
        return None
    return (f"{what} needs a goal-reaching task: task {task.name} does not declare goal_reaching = True (success "
            "is a place the robot reaches and ends its episode at, from one start distribution for every goal); "
            "declare it, or set prior: rigid and selection: train")


@dataclass(frozen=True)
class Reference:
    """A base's own successful episodes on its own goal: their states ``[M, D]`` and end states ``[E, D]``."""

    states: np.ndarray
    ends: np.ndarray
    episodes: int
    env_steps: int
    before_ends: np.ndarray | None = None
    """``[E, D]``: the observation each successful episode's last action was chosen on (its last step's start)"""
    goal: tuple[float, ...] = ()
    """the base's own goal, which its episodes drove to"""

    @property
    def success_rate(self) -> float:
        return len(self.ends) / max(self.episodes, 1)


def simulate_reference(task: Task, policy: Any, goal: tuple[float, ...], episodes: int = REFERENCE_EPISODES,
                       seed: int = REFERENCE_SEED) -> Reference:
    """Drive ``policy`` (its deterministic mean) on its own ``goal``: one episode per sub-env, within the task's
    training time limit where it has one (a base reaches its goal within the limit it was trained under), the
    successful ones kept (see the module docstring)."""
    limit = {"max_episode_steps": task.train_steps} if "max_episode_steps" in task.params_model.model_fields else {}
    rollout = Rollout(task.make_vec(episodes, goal=goal, **limit), seed)

    def actor(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return policy(torch.as_tensor(obs, dtype=torch.float32)).numpy()

    segment = rollout.first_episodes(actor)
    rollout.close()
    scored = segment.episodes
    states, ends, before = [], [], []
    for row, length, success in zip(scored.env_index, scored.lengths, scored.success, strict=True):
        if success:
            states.append(segment.obs[:length, row])
            ends.append(segment.next_obs[length - 1, row])
            before.append(segment.obs[length - 1, row])
    dim = segment.obs.shape[-1]
    return Reference(np.concatenate(states).astype(np.float32) if states else np.zeros((0, dim), np.float32),
                     np.asarray(ends, np.float32).reshape(-1, dim), episodes, int(scored.lengths.sum()),
                     np.asarray(before, np.float32).reshape(-1, dim), tuple(float(v) for v in goal))


def reference_episodes(task: Task, entry: Any, cache: ArtifactCache | None = None,
                       episodes: int = REFERENCE_EPISODES, seed: int = REFERENCE_SEED) -> Reference:
    """:func:`simulate_reference` of a store entry (``BasePolicy``) on its own goal, through the artifact cache
    (keyed by the weights' sha256, the goal, the task and the simulation's size and seed)."""
    recipe = {"kind": "reference", "task": task.name, "goal": [float(v) for v in entry.goal],
              "weights": entry.manifest.get("sha256") or entry.name, "episodes": int(episodes), "seed": int(seed),
              "expert": task.expert_version, "format": 2}
    made: list[Reference] = []

    def build(tmp) -> None:
        ref = simulate_reference(task, entry.policy, tuple(entry.goal), episodes, seed)
        made.append(ref)
        buf = io.BytesIO()
        np.savez(buf, states=ref.states, ends=ref.ends, before_ends=ref.before_ends, goal=np.asarray(ref.goal),
                 meta=np.array([ref.episodes, ref.env_steps], np.int64))
        tmp.write_bytes(buf.getvalue())

    path = (cache or ArtifactCache()).get_or_build(recipe, build, suffix=".npz")
    if made:
        return made[0]
    with np.load(path, allow_pickle=False) as f:
        return Reference(f["states"], f["ends"], int(f["meta"][0]), int(f["meta"][1]), f["before_ends"],
                         tuple(float(v) for v in f["goal"]))


def demo_ends(demos: Demos) -> tuple[np.ndarray, np.ndarray]:
    """The demo's end states at success ``[E, D]`` (the last observation of every episode that terminated) and the
    observations their last actions were chosen on."""
    return demos.next_obs[demos.terminated], demos.obs[demos.terminated]


def goal_estimates(ends: torch.Tensor, before: torch.Tensor, reach: float) -> torch.Tensor:
    """Each episode's end position moved on by ``reach`` along its last step's direction ``[E, k]`` (module
    docstring); an end reached by no move stays where it is."""
    step = ends - before
    norm = step.norm(dim=-1, keepdim=True)
    return ends + torch.where(norm > 1e-9, reach * step / norm.clamp(min=1e-9), torch.zeros_like(step))


def _subsample(x: np.ndarray, n: int) -> np.ndarray:
    """At most ``n`` rows of ``x``, evenly spaced (deterministic)."""
    if len(x) <= n:
        return x
    return x[np.linspace(0, len(x) - 1, n).round().astype(np.int64)]


class StateEvidence:
    """How much the demo's states, under an observation map, look like one base's own episodes (module
    docstring). ``position``: the observation indices of the robot's position (the geometry's first group)."""

    def __init__(self, demo_states: np.ndarray, ends: tuple[np.ndarray, np.ndarray], reference: Reference,
                 position: tuple[int, ...], length_scale: float) -> None:
        #: False when the base reached its own goal in none of its reference episodes: nothing to compare with, so
        #: every score is infinite (such a member is kept only if every member is alike) and no prior comes from it
        self.usable = len(reference.ends) > 0
        self.reference_success = reference.success_rate
        if not self.usable:  # a stand-in reference, never scored
            one = demo_states[:1]
            reference = Reference(one, one, 1, 0, one, tuple(float(v) for v in one[0, list(position)]))
        ref = torch.as_tensor(_subsample(reference.states, MAX_REFERENCE_STATES))
        self.scale = ref.std(0, correction=0).clamp(min=1e-3)
        self.reference = ref / self.scale
        self.demo = torch.as_tensor(_subsample(demo_states, MAX_DEMO_STATES))
        self.position = list(position)
        self.end_centre = torch.as_tensor(reference.goal, dtype=torch.float32)[:len(position)]
        base_ends = torch.as_tensor(reference.ends)[:, self.position]
        base_before = torch.as_tensor(reference.before_ends)[:, self.position]
        #: how far short of its own goal the base's episodes end (about the success region's radius)
        self.reach = float((base_ends - self.end_centre).norm(dim=-1).mean())
        base_goals = goal_estimates(base_ends, base_before, self.reach)
        spread = (base_goals - self.end_centre).pow(2).sum(1).mean()
        self.end_spread2 = float(max(spread, (0.05 * length_scale) ** 2))
        end_rows, before_rows = (torch.as_tensor(x) for x in ends)
        # the demo's ends with their positions moved to its goal estimates: what a map must carry onto the goal
        self.ends = end_rows.clone()
        if len(end_rows):
            self.ends[:, self.position] = goal_estimates(end_rows[:, self.position], before_rows[:, self.position],
                                                         self.reach)

    @property
    def has_ends(self) -> bool:
        """A prior can be identified: the demo has an end at success and the base one to carry it onto."""
        return len(self.ends) > 0 and self.usable

    def demo_end_position(self) -> torch.Tensor:
        """The mean of the demo's goal estimates (what a rigid motion must carry onto :attr:`end_centre`, the
        base's goal)."""
        return self.ends[:, self.position].mean(0)

    def scores(self, a: torch.Tensor, b: torch.Tensor, chunk: int = 32) -> tuple[torch.Tensor, torch.Tensor]:
        """``(path [P], end [P])`` of ``P`` observation maps x -> A x + b (A [P, D, D], b [P, D])."""
        paths, ends = [], []
        with torch.no_grad():
            for i in range(0, len(a), chunk):
                ai, bi = a[i:i + chunk], b[i:i + chunk]
                mapped = (self.demo @ ai.mT + bi[:, None]) / self.scale  # [p, N, D]
                d2 = torch.cdist(mapped, self.reference[None].expand(len(ai), -1, -1)).pow(2)
                paths.append(d2.min(-1).values.mean(-1) / self.demo.shape[1])
                if self.has_ends:
                    end_pos = (self.ends @ ai.mT + bi[:, None])[..., self.position]  # [p, E, k]
                    ends.append((end_pos - self.end_centre).pow(2).sum(-1).mean(-1) / self.end_spread2)
                else:
                    ends.append(torch.zeros(len(ai)))
        return torch.cat(paths), torch.cat(ends)

    def score_of(self, a: torch.Tensor | None, b: torch.Tensor | None) -> dict[str, float]:
        """The evidence of one map (None: the identity, the base seeing the demo's states as they are)."""
        dim = self.demo.shape[1]
        a = torch.eye(dim) if a is None else a.detach().to(torch.float32)
        b = torch.zeros(dim) if b is None else b.detach().to(torch.float32)
        if not self.usable:
            return {"path": math.inf, "end": math.inf, "score": math.inf, "reference_success": 0.0}
        path, end = self.scores(a[None], b[None])
        total = float(path[0] + end[0])
        return {"path": round(float(path[0]), 4), "end": round(float(end[0]), 4),
                "score": total if math.isfinite(total) else math.inf,
                "reference_success": round(self.reference_success, 3)}
