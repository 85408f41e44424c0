"""The geometric prior of observation alignment: T(s) as a rigid motion, of the symmetry the task declares.

The motion is a rotation about the vertical axis and a translation, acting on the observation as the task's
:class:`~geoadapt.tasks.Geometry` says: every position group moves (its first two coordinates rotate, all of them
shift), every planar vector rotates, the rest stays. On CarGoal that is the rigid motion of the plane; on the Sawyer
arm a rotation about the base's axis and a shift in space of the hand (and its previous-frame copy).

The paper restricts T to affine maps "to exploit simple geometric priors such as rigid transformation"
(section 5). In CarGoal a rigid motion x -> R(theta) x + t moves the position to R p + t, rotates the heading
and the velocity, and leaves yaw rate and steering alone (:data:`geoadapt.envs.cargoal.OBS_POSITION`,
:data:`~geoadapt.envs.cargoal.OBS_PLANAR_VECTORS`), so the dynamics are equivariant and a base policy composed
with the right rigid T drives to the rotated goal. :func:`fit_rigid_prior` finds that T from the demos alone:
a global grid over theta (no shift), then a small CEM over (theta, t_x, t_y), all on the adapter's own offline
loss and with every candidate evaluated in one batched call (the objective's
:meth:`~geoadapt.losses.ImitationLoss.population_losses`: this module needs the objective it is given, never the
losses module itself). The optimiser then refines the full affine T from there.

Measured on the shipped store, target (21.2, 21.2), 2,000 demo timesteps, 5 seeds: the prior alone finds
theta within 3 degrees of the exact re-alignment for every base (-45, 45 and 135 degrees), and each of those
rigid T's alone succeeds in 100% of episodes. From the identity, CEM's affine T for the 135-degree base
succeeded in 13-79% of episodes, and the lowest-loss rule often chose it (0.53 mean success over 5 seeds,
against 0.95 from the prior).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from geoadapt.tasks.base import Geometry

if TYPE_CHECKING:  # annotations only: geoadapt.losses builds on the adapters package, geoadapt.evidence on rollouts
    from geoadapt.evidence import StateEvidence
    from geoadapt.losses import DemoBatch, ImitationLoss


def rigid_affine(params: torch.Tensor, obs_dim: int, geometry: Geometry) -> tuple[torch.Tensor, torch.Tensor]:
    """``params`` [P, 1 + k] = (theta, t_1..t_k), k = the geometry's shift dimension -> the observation's affine map
    (A [P, D, D], b [P, D]) of the rigid motion x -> R(theta) x + t: positions and planar vectors rotated about the
    vertical axis, the positions shifted by t."""
    theta, shift = params[:, 0], params[:, 1:1 + geometry.shift_dim]
    c, s = torch.cos(theta), torch.sin(theta)
    a = torch.eye(obs_dim, dtype=params.dtype).repeat(len(params), 1, 1)
    for i, j in (*(p[:2] for p in geometry.positions), *geometry.planar_vectors):
        a[:, i, i], a[:, i, j], a[:, j, i], a[:, j, j] = c, -s, s, c
    b = torch.zeros(len(params), obs_dim, dtype=params.dtype)
    for group in geometry.positions:
        for k, index in enumerate(group):
            b[:, index] = shift[:, k]
    return a, b


def rigid_action_affine(params: torch.Tensor, act_dim: int,
                        geometry: Geometry) -> tuple[torch.Tensor, torch.Tensor]:
    """The action side of a rigid motion ``params`` [P, 1 + k]: the geometry's action vectors rotated back by
    -theta (what a base acting in its own frame must be turned by), every other action dimension unchanged."""
    c, s = torch.cos(-params[:, 0]), torch.sin(-params[:, 0])
    a = torch.eye(act_dim, dtype=params.dtype).repeat(len(params), 1, 1)
    for i, j in geometry.action_vectors:
        a[:, i, i], a[:, i, j], a[:, j, i], a[:, j, j] = c, -s, s, c
    return a, torch.zeros(len(params), act_dim, dtype=params.dtype)


@dataclass(frozen=True)
class RigidPrior:
    """The rigid motion found: ``theta`` (radians), ``shift`` (metres) and its loss on all the demos."""

    theta: float
    shift: tuple[float, ...]
    loss: float

    def as_info(self) -> dict[str, float]:
        shifts = {f"shift_{axis}": round(v, 3) for axis, v in zip("xyz", self.shift, strict=False)}
        return {"theta_deg": round(math.degrees(self.theta), 2), **shifts, "loss": self.loss}


@dataclass(frozen=True)
class RigidSearch:
    """``grid`` angles, then ``iterations`` of CEM with ``population`` and ``elites`` around the best angle
    (initial std ``theta_std`` radians, ``shift_std`` metres; None: the task's length scale), on at most ``rows``
    demo timesteps."""

    grid: int = 72
    iterations: int = 15
    population: int = 64
    elites: int = 8
    theta_std: float = 0.2
    shift_std: float | None = None
    rows: int = 1024


def fit_rigid_prior(adapter, objective: ImitationLoss, batch: DemoBatch, generator: torch.Generator, geometry: Geometry,
                    search: RigidSearch = RigidSearch()) -> RigidPrior:
    """Set ``adapter`` (an :class:`~geoadapt.adapters.obs_align.ObsAlign`) to the rigid T of lowest
    ``objective`` on ``batch`` (module docstring), of the task's ``geometry``, and return it."""
    rows = batch if len(batch) <= search.rows else batch.rows(
        torch.randperm(len(batch), generator=generator)[: search.rows])

    def losses(params: torch.Tensor) -> torch.Tensor:
        flat = adapter.rigid_flat(params, geometry)
        return torch.nan_to_num(objective.population_losses(adapter, rows, flat), nan=math.inf)

    k = geometry.shift_dim
    rotation = geometry.obs_rotation or getattr(adapter, "rotates_actions", False)
    if rotation:
        theta = torch.arange(search.grid, dtype=torch.float32) * (2 * math.pi / search.grid) - math.pi
        theta_std = search.theta_std
    else:  # its actions rotate with the frame: an observation alignment can only translate (Geometry)
        theta, theta_std = torch.zeros(1), 0.0
    grid = torch.cat([theta[:, None], torch.zeros((len(theta), k))], 1)
    mu = grid[losses(grid).argmin()].clone()
    shift_std = geometry.length_scale if search.shift_std is None else search.shift_std
    std = torch.tensor([theta_std, *([shift_std] * k)])
    for _ in range(search.iterations):
        pop = torch.cat([mu[None], mu + std * torch.randn((search.population - 1, 1 + k), generator=generator)])
        elites = pop[torch.topk(losses(pop), search.elites, largest=False).indices]
        mu, std = elites.mean(0), elites.std(0).clamp(min=1e-3)
        if not rotation:
            std[0] = 0.0
    adapter.set_flat(adapter.rigid_flat(mu[None], geometry)[0])
    with torch.no_grad():
        loss = float(objective(adapter, batch))
    theta_wrapped = math.remainder(float(mu[0]), 2 * math.pi)
    return RigidPrior(theta_wrapped, tuple(float(v) for v in mu[1:]), loss)


@dataclass(frozen=True)
class StatesSearch:
    """``grid`` angles over the circle, then ``fine`` angles within one grid step either side of the best."""

    grid: int = 180
    fine: int = 41


def rigid_to_end(theta: torch.Tensor, evidence: StateEvidence, shift_dim: int) -> torch.Tensor:
    """Rigid motions ``[P, 1 + k]`` with angles ``theta`` [P], each shifted so that it carries the demo's mean end
    position onto the base's mean end (the rotation acts on the first two coordinates, about the vertical axis)."""
    end = evidence.demo_end_position()
    c, s = torch.cos(theta), torch.sin(theta)
    rotated = end[:shift_dim].expand(len(theta), -1).clone()
    rotated[:, 0], rotated[:, 1] = c * end[0] - s * end[1], s * end[0] + c * end[1]
    return torch.cat([theta[:, None], evidence.end_centre[None, :shift_dim] - rotated], 1)


def fit_states_prior(adapter, evidence: StateEvidence, geometry: Geometry,
                     search: StatesSearch = StatesSearch()) -> RigidPrior:
    """Set ``adapter`` to the rigid motion under which the demo's states look most like its base's own episodes
    (:mod:`geoadapt.evidence`): every candidate carries the demo's end at success onto the base's end exactly
    (:func:`rigid_to_end`), and the angle is the one of lowest evidence score, path and end together, over a grid
    then a finer grid about its best. A task whose actions rotate with the frame, under a class that cannot turn
    them back, has only the translation (angle 0). ``RigidPrior.loss`` is the evidence score."""
    k, dim = geometry.shift_dim, evidence.demo.shape[1]

    def scores(theta: torch.Tensor) -> torch.Tensor:
        params = rigid_to_end(theta, evidence, k)
        a, b = rigid_affine(params, dim, geometry)
        path, end = evidence.scores(a, b)
        return torch.nan_to_num(path + end, nan=math.inf)

    if geometry.obs_rotation or getattr(adapter, "rotates_actions", False):
        step = 2 * math.pi / search.grid
        theta = torch.arange(search.grid, dtype=torch.float32) * step - math.pi
        best = theta[scores(theta).argmin()]
        theta = best + torch.linspace(-step, step, search.fine)
    else:
        theta = torch.zeros(1)
    losses = scores(theta)
    params = rigid_to_end(theta[losses.argmin()][None], evidence, k)
    adapter.set_flat(adapter.rigid_flat(params, geometry)[0])
    theta_wrapped = math.remainder(float(params[0, 0]), 2 * math.pi)
    return RigidPrior(theta_wrapped, tuple(float(v) for v in params[0, 1:]), float(losses.min()))
