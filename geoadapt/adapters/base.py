"""What every target policy class shares: frozen bases, one flat parameter view, Gaussian log-likelihoods.

An adapter is an ``nn.Module`` whose *registered* parameters are only its own trainable ones: the frozen base
policies are kept in a plain tuple (not registered), so ``parameters()``, ``state_dict()`` and the flat view
never contain a base weight, and an optimiser cannot touch them.

Deterministic evaluation mode (the same rule for every class): act with the mean of the action distribution's
selected component. Single-component classes (alignments, residual, scratch) have one component, so the
action is the distribution's mean. Switching classes act with the mean of one base policy: soft switching the
highest-weight base ``argmax_tau W(s, tau)``, hard switching the base chosen by the hysteresis rule (which,
with epsilon = 0, is the same argmax). ``last_choice`` records which base acted, per car.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import numpy as np
import pydantic
import torch
from torch import nn
from torch.distributions import Distribution, Independent, Normal

from geoadapt.policies.mlp import GaussianMLPPolicy

LOG_2PI = math.log(2.0 * math.pi)
#: An action box (low, high), which the env clips every action into: the task's (``Task.action_bounds``), which
#: :func:`geoadapt.adapters.build_adapter` gives an adapter (:meth:`Adapter.set_action_box`).
Box = tuple[tuple[float, ...], tuple[float, ...]]
_AT_BOUND = 1e-6


def gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Diagonal Gaussian log density summed over the last axis (closed form, so it works under ``vmap``)."""
    z = (actions - mean) * torch.exp(-log_std)
    return (-0.5 * z.pow(2) - log_std - 0.5 * LOG_2PI).sum(-1)


def log_ndtr(x: torch.Tensor) -> torch.Tensor:
    """log Phi(x), the standard normal log-CDF, stable for very negative x (an asymptotic series below -10).

    Written with ``erfc`` because ``torch.special.log_ndtr`` has no ``vmap`` batching rule (a slow fallback).
    """
    direct = torch.log(0.5 * torch.erfc(-x.clamp(min=-10.0) * (0.5**0.5)))
    xa = x.clamp(max=-10.0)
    asymptotic = -0.5 * xa.pow(2) - torch.log(-xa) - 0.5 * LOG_2PI + torch.log1p(-xa.pow(-2) + 3.0 * xa.pow(-4))
    return torch.where(x > -10.0, direct, asymptotic)


def censored_log_prob(mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor, box: Box) -> torch.Tensor:
    """Log-likelihood of an *executed* action under a Gaussian censored to the action box (a Tobit model).

    The env clips the sampled action, so an executed action on a bound has probability mass
    ``P(raw <= low) = Phi((low - mu) / sigma)`` (or ``P(raw >= high)``) and one inside the box the Gaussian
    density. Unlike a likelihood of the raw mean, it does not penalise a base whose mean lies beyond the bound
    the demo action sits on (PPO policies saturate: their gas mean is often 2-3), and unlike clipping the mean
    it keeps a gradient everywhere. Summed over the last axis; closed form, usable under ``vmap``.
    """
    low = torch.tensor(box[0], dtype=mean.dtype)
    high = torch.tensor(box[1], dtype=mean.dtype)
    inv_std = torch.exp(-log_std)
    z = (actions - mean) * inv_std
    density = -0.5 * z.pow(2) - log_std - 0.5 * LOG_2PI
    below = log_ndtr((low - mean) * inv_std)
    above = log_ndtr((mean - high) * inv_std)
    out = torch.where(actions <= low + _AT_BOUND, below, torch.where(actions >= high - _AT_BOUND, above, density))
    return out.sum(-1)


def clip_to_box(action: torch.Tensor, box: Box) -> torch.Tensor:
    """The action the env executes: clipped to the action box (elementwise, usable under ``vmap``)."""
    return torch.minimum(torch.maximum(action, action.new_tensor(box[0])), action.new_tensor(box[1]))


def executed_log_prob(mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor, box: Box) -> torch.Tensor:
    """Gaussian log density of ``actions`` around the *executed* mean: the mean clipped to the action box.

    A deterministic policy executes its box-clipped mean, so two bases whose means are saturated beyond the same
    bound execute the same action and score the same; the raw (or censored) density instead ranks them by how
    far beyond the bound their unexecuted means lie. Summed over the last axis; closed form, usable under
    ``vmap``.
    """
    return gaussian_log_prob(clip_to_box(mean, box), log_std, actions)


def affine(x: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``x @ a.T + b``, written as ``(a @ x.T).T + b``: the same numbers, but under ``vmap`` over a population of
    ``a`` with ``x`` shared (the demo rows), the product is one matrix multiply for all members instead of a
    batched one over copies of ``x`` (action re-alignment's head: 1.3 ms -> 0.28 ms for 256 members x 256 rows)."""
    return (a @ x.transpose(-2, -1)).transpose(-2, -1) + b  # mT, spelt so that ONNX exports it


def identity_affine(dim: int) -> tuple[nn.Parameter, nn.Parameter]:
    """``A = I``, ``b = 0``: the affine T the alignments start from."""
    return nn.Parameter(torch.eye(dim)), nn.Parameter(torch.zeros(dim))


class FrozenOf:
    """``fn(obs)`` of a frozen base, kept for the last observation tensor and reused while that same tensor comes
    back unmodified (same object, same in-place version): full-batch fits (sgd) and CEM pass the same demo tensor
    every iteration, so the base's part of the computation is done once. Any other tensor is computed afresh."""

    def __init__(self, fn: Callable[[torch.Tensor], Any]) -> None:
        self.fn = fn
        self._last: tuple[torch.Tensor, int, Any] | None = None

    def __call__(self, obs: torch.Tensor) -> Any:
        last = self._last
        if last is not None and last[0] is obs and last[1] == obs._version:
            return last[2]
        with torch.no_grad():
            value = self.fn(obs)
        self._last = (obs, obs._version, value)
        return value


class ClassFields(pydantic.BaseModel, extra="forbid", frozen=True):
    """A target class's own trial fields, validated. A class with fields of its own subclasses this in its own
    file; a trial's flat field of the same name (``epsilon``, ``alpha``, ``prior``, ``demo_noise``) sets one,
    and a flat field no class model declares does not apply to that class."""

    demo_noise: float = pydantic.Field(0.0, ge=0.0, allow_inf_nan=False)
    """std of the demonstrator's DART action noise (:mod:`geoadapt.demos`): none unless a class needs it"""


class Adapter(nn.Module):
    """A target policy class over frozen base policies (see the module docstring).

    Subclasses implement :meth:`log_prob`, :meth:`distribution` and :meth:`act`; unimodal ones implement
    :meth:`mean_log_std` and inherit the other three. What a trial and the report need to know of a class
    (its traits, its own fields, how it is built) it declares here, in its own file, so that no other file
    names it.
    """

    name: ClassVar[str] = ""
    #: True for the classes built over all bases at once (switching); False for one base (the ensemble fits
    #: one adapter per base) and for a class that uses no base.
    multi_base: ClassVar[bool] = False
    #: False for a class with no base policy at all (``scratch``): one adapter, built without bases.
    uses_bases: ClassVar[bool] = True
    #: True for the paper's geometric classes, which reuse the bases through a map of the observations or the
    #: actions or a choice among the bases; the report sets them against the residual and learning from scratch.
    geometric: ClassVar[bool] = False
    #: True for a class built on the bases' penultimate features h = pi_-1(s) and last layer (``features``,
    #: ``head``, ``mean_head``): a base that cannot give them says why in ``features_missing``, and the class is
    #: refused over it (:func:`geoadapt.adapters.check_bases`)
    needs_features: ClassVar[bool] = False
    #: the class's own trial fields (:class:`ClassFields`: their defaults and ranges)
    fields_model: ClassVar[type[ClassFields]] = ClassFields
    #: the report draws this class's trajectory first (the paper's Fig. 2 shows a base re-used by alignment)
    report_trajectory_first: ClassVar[bool] = False
    #: the optimiser refines the class's prior near where it lies (True: a prior close to the answer, obs_align's
    #: rigid T; CEM then starts with a small sigma) or searches from it as widely as from the identity (False: a
    #: prior that is the answer where the states confirm it, kept alone there, and only a start elsewhere)
    refines_prior: ClassVar[bool] = True
    #: the BC loss of the class (:class:`geoadapt.losses.ImitationLoss`): "nll" (likelihood censored to the action
    #: box: a saturated base mean is no error), "nll_raw" (the plain Gaussian density: the mean itself is pulled
    #: onto the demo action) or "mse_executed" (squared error of the box-clipped mean)
    bc_loss: ClassVar[str] = "nll"

    @classmethod
    def members(cls, n_bases: int) -> list[int | None]:
        """The adapters a trial fits, by base index: one per base for a single-base class (the paper's ensemble
        keeps the lowest-loss one), a single one (None) over all bases or over none."""
        if cls.uses_bases and not cls.multi_base:
            return list(range(n_bases))
        return [None]

    @classmethod
    def build(cls, bases: Sequence[GaussianMLPPolicy], base_index: int | None, fields: ClassFields,
              generator: torch.Generator) -> Adapter:
        """A fresh (identity-initialised where the class has an identity) adapter: over ``bases[base_index]``
        for a single-base class, all ``bases`` otherwise; ``generator`` draws any random initialisation."""
        raise NotImplementedError(f"{cls.__name__} does not say how it is built")

    @classmethod
    def build_for_task(cls, task: Any, fields: ClassFields, generator: torch.Generator) -> Adapter:
        """A fresh adapter of a class that uses no base, given no bases: sized by ``task`` (a
        :class:`geoadapt.tasks.Task`: its ``obs_dim`` and ``act_dim``). Default: :meth:`build` with no bases."""
        return cls.build([], None, fields, generator)

    @classmethod
    def default_loss(cls) -> str:
        """The kind of :class:`geoadapt.losses.ImitationLoss` a trial minimises: the class's BC loss."""
        return cls.bc_loss

    def __init__(self, bases: Sequence[GaussianMLPPolicy]) -> None:
        super().__init__()
        for b in bases:
            b.freeze()
        # A tuple is not registered by nn.Module: the bases stay outside parameters() and state_dict().
        self.bases: tuple[GaussianMLPPolicy, ...] = tuple(bases)
        self.last_choice: np.ndarray | None = None

    # --- the policy --------------------------------------------------------------------------------------
    def mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError(f"{type(self).__name__} is not a unimodal Gaussian policy")

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor, censored: bool = False) -> torch.Tensor:
        """log pi_theta(a | s) per sample (closed form; usable under ``vmap``). ``censored``: the likelihood of
        an executed (clipped) action, :func:`censored_log_prob` (what the BC loss uses)."""
        mean, log_std = self.mean_log_std(obs)
        if censored:
            return censored_log_prob(mean, log_std.expand_as(mean), actions, self.action_box)
        return gaussian_log_prob(mean, log_std.expand_as(mean), actions)

    def distribution(self, obs: torch.Tensor) -> Distribution:
        """The action distribution (for BC, AWR and PPO): log_prob, entropy and sample per row."""
        mean, log_std = self.mean_log_std(obs)
        return Independent(Normal(mean, log_std.exp().expand_as(mean), validate_args=False), 1,
                           validate_args=False)

    @torch.no_grad()
    def sample(self, obs: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """One stochastic action per row, drawn with ``generator`` (never the global generator)."""
        mean, log_std = self.mean_log_std(obs)
        return mean + log_std.exp() * torch.randn(mean.shape, generator=generator, dtype=mean.dtype)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic action (same as :meth:`act` for stateless classes)."""
        return self.mean_log_std(obs)[0]

    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        """The mean of the action distribution (what the MSE loss fits; usable under ``vmap``)."""
        return self.mean_log_std(obs)[0]

    def log_weights(self, obs: torch.Tensor) -> torch.Tensor:
        """log W(s, tau) over the bases, for the switching loss; a class that does not switch has none."""
        raise ValueError(f"the switching loss needs a switching adapter; {type(self).__name__} has no weights W")

    @torch.no_grad()
    def demo_posterior(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor | None:
        """p(tau | s, a) over the bases for every demo timestep (what the switching loss fits W to); None for a
        class that does not switch."""
        return None

    _action_box: Box | None = None

    @property
    def action_box(self) -> Box:
        """The task's action box (low, high), which the env clips every action into: given by
        :func:`~geoadapt.adapters.build_adapter` from its task, or :meth:`set_action_box`; no robot's box by
        default (an adapter built by hand without one is refused here, rather than given another task's)."""
        if self._action_box is None:
            raise ValueError(f"{type(self).__name__} has no action box: build it with build_adapter(..., task=...) "
                             "or call set_action_box(*task.action_bounds)")
        return self._action_box

    def set_action_box(self, low, high) -> Adapter:
        """Take the task's action box (``Task.action_bounds``) for the likelihoods and losses of executed
        actions."""
        self._action_box = (tuple(float(v) for v in low), tuple(float(v) for v in high))
        return self

    def clip(self, action: torch.Tensor) -> torch.Tensor:
        """``action`` as the env executes it: clipped to the task's action box."""
        return clip_to_box(action, self.action_box)

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action of the evaluation mode (module docstring)."""
        return self.forward(obs)

    def reset(self, mask: np.ndarray) -> None:
        """Episode starts for the cars in ``mask``; stateless classes have nothing to reset."""

    # --- the deterministic policy as a pure function (what an export traces) ------------------------------
    #: the name of the state a class carries from one step to the next, kept per row by :meth:`act` (hard
    #: switching: the acting member); None for a stateless class. An export takes it as an explicit input and
    #: output of this name (:mod:`geoadapt.export`).
    state_name: ClassVar[str | None] = None
    #: what that state holds, for the exported file's signature
    state_help: ClassVar[str] = ""

    def initial_state(self, n: int) -> torch.Tensor | None:
        """The state of ``n`` rows whose episodes begin (None: the class is stateless)."""
        return None

    def step(self, obs: torch.Tensor, state: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """:meth:`act` as a pure function of the observations and the state: ``(actions, next state)``, changing
        nothing of the adapter, with no Python branch on a value or a batch size (so it traces into a graph that
        holds for every batch). Stateless classes: ``forward`` and the state as given."""
        return self.forward(obs), state

    # --- before the optimiser: the demos ---------------------------------------------------------------------
    def observe_demos(self, obs: torch.Tensor) -> None:
        """See the demo states before fitting. Classes over frozen bases use the bases' normalisers and ignore
        them; a class with its own normaliser sets it from the offline data."""

    def fit_prior(self, objective: Any, batch: Any, generator: torch.Generator,
                  geometry: Any = None, evidence: Any = None) -> dict[str, float] | None:
        """Initialise from the demos before the optimiser runs (the class's prior, e.g. obs_align's rigid T) and
        describe what was found; None: the class has no prior and stays at its identity. ``evidence``: what the
        demo's states show against this member's base (:class:`geoadapt.evidence.StateEvidence`), for a prior
        identified from states; None where the trial has none."""
        return None

    def observation_map(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The affine map (A, b) the base sees the observation through, x -> A x + b (None: the observation as it
        is). State evidence (:mod:`geoadapt.evidence`) scores a member through it."""
        return None

    # --- one flat-vector view of the trainable parameters ------------------------------------------------
    def trainable(self) -> list[tuple[str, nn.Parameter]]:
        return [(n, p) for n, p in self.named_parameters() if p.requires_grad]

    @property
    def num_params(self) -> int:
        return sum(p.numel() for _, p in self.trainable())

    def get_flat(self) -> torch.Tensor:
        """All trainable parameters as one detached 1-D float32 tensor (the same order as :meth:`unflatten`)."""
        return torch.cat([p.detach().reshape(-1) for _, p in self.trainable()]).to(torch.float32).clone()

    def unflatten(self, flat: torch.Tensor) -> dict[str, torch.Tensor]:
        """A 1-D vector -> ``{name: tensor}`` for ``torch.func.functional_call`` (works under ``vmap``)."""
        out, i = {}, 0
        for n, p in self.trainable():
            out[n] = flat[i:i + p.numel()].reshape(p.shape)
            i += p.numel()
        if i != flat.shape[-1]:
            raise ValueError(f"flat vector has {flat.shape[-1]} numbers, {type(self).__name__} has {i}")
        return out

    @torch.no_grad()
    def set_flat(self, flat: torch.Tensor) -> None:
        for n, value in self.unflatten(torch.as_tensor(flat, dtype=torch.float32)).items():
            self.get_parameter(n).copy_(value)

    def adapter_state(self) -> dict[str, np.ndarray]:
        """The adapter's own state (trainable parameters, plus its own buffers if any) as numpy arrays."""
        return {k: v.detach().cpu().numpy().copy() for k, v in self.state_dict().items()}

    def load_adapter_state(self, state: dict[str, np.ndarray]) -> None:
        self.load_state_dict({k: torch.as_tensor(v) for k, v in state.items()})


class SingleBaseAdapter(Adapter):
    """An adapter over exactly one base policy (the paper's ensemble fits one per base)."""

    @classmethod
    def build(cls, bases: Sequence[GaussianMLPPolicy], base_index: int | None, fields: ClassFields,
              generator: torch.Generator) -> Adapter:
        return cls(bases[0 if base_index is None else base_index])

    def __init__(self, base: GaussianMLPPolicy) -> None:
        super().__init__([base])

    @property
    def base(self) -> GaussianMLPPolicy:
        return self.bases[0]
