"""Sweep specs: YAML files under ``sweeps/`` mapped onto typed models that reject unknown keys.

A spec names the sweep, the base-policy store, the target goal(s), the fixed part of every trial's
:class:`geoadapt.trial.TrialConfig`, a search space over any trial field (or an explicit list of ``configs``), the
search algorithm, repeats over seeds or seed groups (``seeds``), the metric and its reduction, early stopping,
resources, concurrency, the failure policy and tracking. Every error is a
:class:`SpecError` (a :class:`~geoadapt.errors.UsageError`) whose one-line message names the file, the field
and, where the YAML parser knows it, the line. Nothing here imports Ray or MLflow.

Example (``sweeps/example.yaml`` is a complete one)::

    name: example
    fixed: {eval_episodes: 20, iterations: 3}
    space:
      target_class: {grid: [obs_align, hard_switch]}
      optimiser: {grid: [cem, sgd]}
      epsilon: {grid: [0.0, 0.3], when: {target_class: hard_switch}}
    search: {algorithm: grid}
    repeats: 2
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    StrictStr,
    ValidationError,
    model_validator,
)

from geoadapt.errors import UsageError

Scalar = StrictBool | StrictInt | StrictFloat | StrictStr
ALGORITHMS = ("grid", "random", "tpe", "cmaes", "gp")
OPTUNA_ALGORITHMS = ("tpe", "cmaes", "gp")
KINDS = ("grid", "choice", "uniform", "loguniform", "randint")
#: Trial fields the spec sets elsewhere (``targets``, ``base_policies``, ``repeats``): not in ``fixed``/``space``.
RESERVED_FIELDS = {"goal": "targets", "base_policies": "base_policies"}
#: Trial functions by name: ``run_trial`` is the real adaptation; ``noop`` does no work (sweep overhead).
TRIAL_FUNCTIONS = ("run_trial", "noop")


class SpecError(UsageError):
    """A malformed sweep spec; the message names the file, the field and the line where known."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Param(_Model):
    """One searched trial field: exactly one of the distributions, optionally only ``when`` others match.

    ``grid``: every value is tried (all combinations with the other grid parameters); ``choice``: sampled
    uniformly; ``uniform`` / ``loguniform``: ``[low, high]`` floats; ``randint``: ``[low, high]`` integers,
    both ends included. ``when: {field: value or [values]}`` makes the parameter exist only in trials where
    every named field (a fixed or categorical searched field) takes one of those values.
    """

    grid: Annotated[list[Scalar], Field(min_length=1)] | None = None
    choice: Annotated[list[Scalar], Field(min_length=1)] | None = None
    uniform: tuple[float, float] | None = None
    loguniform: tuple[float, float] | None = None
    randint: tuple[StrictInt, StrictInt] | None = None
    when: dict[str, Scalar | list[Scalar]] | None = None

    @model_validator(mode="after")
    def _one_distribution(self) -> Param:
        given = [k for k in KINDS if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of {', '.join(KINDS)} (got {', '.join(given) or 'none'})")
        kind = given[0]
        if kind in ("grid", "choice"):
            values = getattr(self, kind)
            if len(set(map(repr, values))) != len(values):
                raise ValueError(f"{kind}: duplicate values {values}")
        else:
            low, high = getattr(self, kind)
            if not (math.isfinite(low) and math.isfinite(high)):
                raise ValueError(f"{kind}: bounds must be finite, got [{low}, {high}]")
            if kind == "randint" and low > high:
                raise ValueError(f"randint: low {low} must be <= high {high}")
            if kind != "randint" and not low < high:
                raise ValueError(f"{kind}: low {low} must be < high {high}")
            if kind == "loguniform" and low <= 0:
                raise ValueError(f"loguniform: low must be > 0, got {low}")
        if self.when is not None and not self.when:
            raise ValueError("when: empty; name at least one field")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in KINDS if getattr(self, k) is not None)

    @property
    def values(self) -> list[Any] | None:
        """The candidate values of a categorical (grid/choice) parameter, else ``None``."""
        return self.grid if self.grid is not None else self.choice

    def condition(self) -> dict[str, list[Any]]:
        return {k: (v if isinstance(v, list) else [v]) for k, v in (self.when or {}).items()}


class Search(_Model):
    """``algorithm``: grid (every combination of grid parameters; only grid parameters allowed), random (grid
    parameters enumerated, the others sampled ``num_samples`` times per grid point), or Optuna's tpe / cmaes /
    gp samplers through Tune (all parameters sampled, grid ones as categorical; ``num_samples`` trials)."""

    algorithm: Literal["grid", "random", "tpe", "cmaes", "gp"] = "grid"
    num_samples: Annotated[StrictInt, Field(gt=0)] | None = None
    seed: StrictInt = 0


class EarlyStopping(_Model):
    """ASHA (asynchronous successive halving) on a metric the trials report every iteration (e.g. ``train/loss``,
    mode ``min``; the final metrics exist only at the end). Time is Tune's ``training_iteration`` (one per
    reported iteration, plus one for the final report, plus one per seed of a seed group that finishes before its
    last): ``max_t`` must exceed that, or every trial is stopped before its final evaluation. In a seed group the
    per-iteration metric is aggregated over the seeds like the sweep metric (``seeds.aggregate``)."""

    scheduler: Literal["asha"] = "asha"
    metric: StrictStr | None = None  # default: the sweep's metric
    mode: Literal["max", "min"] | None = None
    max_t: Annotated[StrictInt, Field(gt=0)] = 100
    grace_period: Annotated[StrictInt, Field(gt=0)] = 1
    reduction_factor: Annotated[float, Field(gt=1)] = 2.0


class Resources(_Model):
    """Per trial. Rollout workers take no logical CPU: a trial blocks while its evaluation runs on them."""

    cpu: Annotated[float, Field(gt=0)] = 1.0
    gpu: Annotated[float, Field(ge=0)] = 0.0


class Failure(_Model):
    max_retries: Annotated[StrictInt, Field(ge=0)] = 1


class Seeds(_Model):
    """A seed group: each trial runs its config on ``per_trial`` seeds (the trial's ``seed``, ``seed + 1``, ...) in
    lock step and reports ``aggregate`` over them (mean, iqm, lcb: :mod:`geoadapt.sweep.seeds`) under the sweep's
    metric, so the searcher sees one value per config and early stopping acts on the per-iteration aggregate.
    In MLflow each group is a child run of the sweep and each seed a child run of its group."""

    per_trial: Annotated[StrictInt, Field(gt=0)]
    aggregate: Literal["mean", "iqm", "lcb"] = "mean"


class Tracking(_Model):
    experiment: StrictStr | None = None  # default: the sweep's name
    uri: StrictStr | None = None  # default: --tracking-uri, then MLFLOW_TRACKING_URI, then the embedded store


class Rollouts(_Model):
    """The pool of CarGoal rollout workers that evaluate adapters. ``workers``: default max_concurrent_trials
    (0: each trial evaluates in its own process); ``cpus``: logical CPUs per worker, default 0 because the trial
    that submitted an evaluation waits for it (give them CPUs on a cluster where evaluation dominates)."""

    workers: Annotated[StrictInt, Field(ge=0)] | None = None
    cpus: Annotated[float, Field(ge=0)] = 0.0


class SweepSpec(_Model):
    name: Annotated[StrictStr, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")]
    description: StrictStr = ""
    base_policies: StrictStr | None = None
    targets: Annotated[list[tuple[float, float]], Field(min_length=1)] | None = None
    fixed: dict[str, Any] = {}
    space: dict[str, Param] | None = None
    configs: Annotated[list[dict[str, Any]], Field(min_length=1)] | None = None  # explicit trials (grid only)
    search: Search = Search()
    repeats: Annotated[StrictInt, Field(gt=0)] = 1
    seeds: Seeds | None = None
    metric: StrictStr = "eval/success_rate"
    mode: Literal["max", "min"] = "max"
    metric_reduction: Literal["last", "best", "mean"] = "last"  # over one seed's evaluations of the metric
    early_stopping: EarlyStopping | None = None
    resources: Resources = Resources()
    max_concurrent_trials: Annotated[StrictInt, Field(gt=0)] = 2
    failure: Failure = Failure()
    tracking: Tracking = Tracking()
    rollouts: Rollouts = Rollouts()
    storage: StrictStr | None = None  # root of sweep directories; default ./sweep_runs
    trial_fn: Literal["run_trial", "noop"] = "run_trial"

    @property
    def experiment(self) -> str:
        return self.tracking.experiment or self.name

    @property
    def seeds_per_trial(self) -> int:
        """Seeds inside one trial: the seed group's, else ``repeats`` under model-based search (a mean)."""
        if self.seeds is not None:
            return self.seeds.per_trial
        return self.repeats if self.search.algorithm in OPTUNA_ALGORITHMS else 1

    @property
    def aggregate(self) -> str:
        return self.seeds.aggregate if self.seeds is not None else "mean"

    @property
    def rollout_workers(self) -> int:
        return self.max_concurrent_trials if self.rollouts.workers is None else self.rollouts.workers


class LoadedSpec:
    """A validated spec with its source text (logged as an artifact) and hash (a tag)."""

    def __init__(self, spec: SweepSpec, text: str, path: Path | None, lines: dict[tuple, int]) -> None:
        self.spec = spec
        self.text = text
        self.path = path
        self.lines = lines
        self.hash = hashlib.sha256(text.encode()).hexdigest()[:16]

    def where(self, loc: tuple) -> str:
        """``file: field (line N)`` for a location path."""
        return _where(self.path, loc, self.lines)


def _fmt_loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "spec"


def _where(path: Path | None, loc: tuple, lines: dict[tuple, int]) -> str:
    line = None
    for n in range(len(loc), -1, -1):
        if loc[:n] in lines:
            line = lines[loc[:n]]
            break
    src = str(path) if path is not None else "spec"
    return f"{src}: {_fmt_loc(loc)}" + (f" (line {line})" if line is not None and loc else "")


def _line_map(text: str, path: Path | None) -> dict[tuple, int]:
    """Map each key path (and list index) of the YAML document to its 1-based line; reject duplicate keys."""
    lines: dict[tuple, int] = {}

    def walk(node: yaml.Node, loc: tuple) -> None:
        if isinstance(node, yaml.MappingNode):
            seen: set[str] = set()
            for key_node, value_node in node.value:
                key = key_node.value
                if key in seen:
                    raise SpecError(f"{path or 'spec'}: {_fmt_loc((*loc, key))} (line {key_node.start_mark.line + 1}):"
                                    " duplicate key")
                seen.add(key)
                lines[(*loc, key)] = key_node.start_mark.line + 1
                walk(value_node, (*loc, key))
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                lines[(*loc, i)] = item.start_mark.line + 1
                walk(item, (*loc, i))

    root = yaml.compose(text, Loader=yaml.SafeLoader)
    if root is not None:
        walk(root, ())
    return lines


def _pydantic_message(exc: ValidationError, path: Path | None, lines: dict[tuple, int]) -> str:
    err = exc.errors()[0]
    loc = tuple(err["loc"])
    # pydantic appends the union member / tag to loc for unions; keep the part that names the field
    loc = tuple(p for p in loc if not (isinstance(p, str) and ("[" in p or p in {"list", "tuple"} or p.startswith(
        ("function-", "constrained-")))))
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        msg = "unknown key"
    elif msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    if "input" in err and err["type"] not in ("extra_forbidden", "missing") and not isinstance(err["input"], dict):
        msg += f" (got {err['input']!r})"
    return f"{_where(path, loc, lines)}: {msg}"


def parse_spec(text: str, path: Path | None = None) -> LoadedSpec:
    """Parse and validate spec text: the typed model, then the space against the trial's fields and names."""
    try:
        lines = _line_map(text, path)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise SpecError(f"{path or 'spec'}{where}: invalid YAML: {problem}") from None
    if not isinstance(data, dict):
        raise SpecError(f"{path or 'spec'}: a spec is a YAML mapping of keys (name, space, search, ...)")
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as exc:
        raise SpecError(_pydantic_message(exc, path, lines)) from None
    loaded = LoadedSpec(spec, text, path, lines)
    from geoadapt.sweep.space import check_space  # the space needs the trial's registries

    check_space(loaded)
    return loaded


def load_spec(path: str | Path) -> LoadedSpec:
    """Read and validate a spec file; a missing or unreadable file is a :class:`SpecError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise SpecError(f"{path}: spec file not found")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{path}: cannot read spec ({exc.__class__.__name__})") from None
    return parse_spec(text, path)


