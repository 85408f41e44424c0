"""Minari datasets as a demo source: ``minari:DATASET_ID``, a local dataset (under ``$MINARI_DATASETS_PATH``,
default ``~/.minari/datasets``) read with Minari's own API (``minari.load_dataset``, ``iterate_episodes``), and
written with ``minari.create_dataset_from_buffers`` (``geoadapt demos --format minari``). Needs the ``data`` extra
(``pip install 'geoadapt[data]'``: ``minari[hdf5]``); neither reading nor writing needs jax.

What a dataset must be for a task: Box observations of the task's ``obs_dim`` and Box actions of its ``act_dim``,
recorded on the task's env where the dataset names one (its ``env_spec`` id against the task's env's). The goal it
names is its env spec's ``goal`` keyword (as :meth:`MinariReader.write` records it): ``gymnasium.make(id,
goal=...)``, the convention of geoadapt's envs. A dataset whose metadata records no spaces is refused: finding them
would make the dataset's env, which runs the code its spec names.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import warnings
from contextlib import contextmanager
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from geoadapt.demo_sources.base import DemoSourceError, Episode, Need, Reader, Recording, check_goal, episode_of
from geoadapt.files import atomic_write
from geoadapt.tasks import Task, get_task

EXTRA = "pip install 'geoadapt[data]' (minari[hdf5])"


def _minari(what: str) -> Any:
    try:
        import minari
    except ImportError:
        raise DemoSourceError(f"{what}: reading and writing Minari datasets needs the data extra: {EXTRA}") from None
    return minari


def _one_line(exc: BaseException) -> str:
    return " ".join(f"{type(exc).__name__}: {exc}".split())[:300]


def _valid_id(dataset_id: str, label: str) -> None:
    from minari.dataset.minari_dataset import DATASET_ID_RE

    if not DATASET_ID_RE.fullmatch(dataset_id):
        raise DemoSourceError(f"{label}: not a Minari dataset id ((namespace/)name-vN: letters, digits, - and _)")


@cache
def _task_env_id(task_name: str) -> str | None:
    """The Gymnasium id of the task's env: the one it declares (``Task.env_id``), else its env's spec's, from one env
    it makes (None: its env has no registered spec)."""
    task = get_task(task_name)
    if getattr(task, "env_id", None):
        return task.env_id
    try:
        env = task.make_env()
    except Exception:  # a task whose env cannot be made here: its datasets are checked by their spaces alone
        return None
    spec = getattr(env, "spec", None)
    env.close()
    return getattr(spec, "id", None)


def _metadata(data: Path, label: str) -> dict[str, Any]:
    """The dataset's metadata, read as JSON (before Minari reads it), refused unless it records both spaces."""
    try:
        metadata = json.loads((data / "metadata.json").read_text())
    except (OSError, ValueError) as exc:
        raise DemoSourceError(f"{label}: not a readable Minari dataset (metadata.json: {_one_line(exc)})") from None
    missing = [k for k in ("observation_space", "action_space") if not isinstance(metadata.get(k), str)]
    if not isinstance(metadata, dict) or missing:
        raise DemoSourceError(f"{label}: its metadata records no {' and '.join(missing) or 'fields'} (geoadapt "
                              "does not make a dataset's env to find its spaces)")
    return metadata


def _check_spaces(dataset: Any, task: Task, label: str) -> None:
    """Box observations and actions of the task's sizes."""
    for part, dim in (("observation_space", task.obs_dim), ("action_space", task.act_dim)):
        space = getattr(dataset, part)
        shape = getattr(space, "shape", None)
        if type(space).__name__ != "Box" or shape != (dim,):
            raise DemoSourceError(f"{label}: field {part!r} is {space}, expected a Box of shape ({dim},) for task "
                                  f"{task.name}")


def _check_env(env_spec: Any, task: Task, label: str) -> None:
    """The env the dataset was recorded on is the task's (when both name one)."""
    recorded, own = getattr(env_spec, "id", None), _task_env_id(task.name)
    if recorded is not None and own is not None and recorded != own:
        raise DemoSourceError(f"{label}: recorded on env {recorded!r}, not on task {task.name}'s {own!r}")


class MinariReader(Reader):
    scheme = "minari"
    description = "a local Minari dataset's id, under $MINARI_DATASETS_PATH"
    paths = False

    def read(self, location: str, task: Task, need: Need) -> Recording:
        label = f"{self.scheme}:{location}"
        minari = _minari(label)
        _valid_id(location, label)
        from minari.storage.datasets_root_dir import get_dataset_path

        data = get_dataset_path(location) / "data"
        if not data.is_dir():
            raise DemoSourceError(f"{label}: no local Minari dataset at {data.parent} (MINARI_DATASETS_PATH: "
                                  f"{os.environ.get('MINARI_DATASETS_PATH', 'unset, ~/.minari/datasets')})")
        _metadata(data, label)
        try:
            dataset = minari.load_dataset(location)
        except Exception as exc:  # a foreign library's reading of a corrupt file: its error, on one line
            raise DemoSourceError(f"{label}: not a readable Minari dataset ({_one_line(exc)})") from None
        _check_spaces(dataset, task, label)
        env_spec = dataset.env_spec
        _check_env(env_spec, task, label)
        kwargs = dict(getattr(env_spec, "kwargs", None) or {})
        goal = check_goal(kwargs.pop("goal", None), task, f"{label}: env_spec.kwargs.goal")
        episodes = self._episodes(dataset, data, task, need, label)
        origin = {"location": str(data.parent), "env": str(getattr(env_spec, "id", None)),
                  "total_episodes": str(dataset.total_episodes), "minari_version": str(dataset.minari_version),
                  **({"env_kwargs": json.dumps(kwargs, sort_keys=True, default=str)} if kwargs else {})}
        return Recording(episodes=episodes, goal=goal, name=label, origin=origin)

    def _episodes(self, dataset: Any, data: Path, task: Task, need: Need, label: str) -> list[Episode]:
        """The dataset's first episodes, as many as ``need`` takes (their lengths from the episodes' metadata), each
        read and checked."""
        names = {"obs": "observations", "next_obs": "observations", "terminated": "terminations",
                 "truncated": "truncations"}
        where = f"{label} ({data / 'main_data.hdf5'})"
        try:
            indices = [int(i) for i in dataset.episode_indices]
            if need.episodes is not None:
                indices = indices[: need.episodes]
            elif need.timesteps is not None:
                steps = np.cumsum([m["total_steps"] for m in dataset.storage.get_episode_metadata(indices)])
                indices = indices[: int(np.searchsorted(steps, need.timesteps)) + 1]
            read = list(dataset.iterate_episodes(indices))  # read whole: Minari's file is closed again
        except Exception as exc:  # a truncated or corrupt file, found where it is read
            raise DemoSourceError(f"{where}: cannot be read ({_one_line(exc)})") from None
        episodes = []
        for i, ep in zip(indices, read, strict=True):
            observations, t = np.asarray(ep.observations), len(np.asarray(ep.actions))
            if observations.ndim < 1 or len(observations) != t + 1:
                raise DemoSourceError(f"{where}: episode {i}: field 'observations' has {len(observations)} rows for "
                                      f"{t} actions (Minari records T + 1 observations)")
            episodes.append(episode_of(f"{where}: episode {i}", observations[:-1], observations[1:], ep.actions,
                                       ep.rewards, ep.terminations, ep.truncations, task, names))
        return episodes

    def check_writable(self, location: str) -> None:
        label = f"{self.scheme}:{location}"
        _minari(label)
        _valid_id(location, label)
        from minari.storage.datasets_root_dir import get_dataset_path

        if get_dataset_path(location).exists():
            raise DemoSourceError(f"{label}: a Minari dataset of that id exists at {get_dataset_path(location)} "
                                  "(Minari datasets are not overwritten: choose another id or version)")

    def write(self, demos: Any, location: str, task: Task, env: dict[str, Any]) -> str:
        """``demos`` as the Minari dataset ``location``, made on the task's env at the demos' goal (recorded in its
        env spec) with ``create_dataset_from_buffers``; written under a temporary root beside the datasets' and
        moved into place whole."""
        self.check_writable(location)
        minari = _minari(location)
        from minari.data_collector.episode_buffer import EpisodeBuffer
        from minari.storage.datasets_root_dir import get_dataset_path

        root = get_dataset_path()
        made = task.make_env(demos.goal, **env)
        buffers = [EpisodeBuffer(id=i, **arrays) for i, arrays in enumerate(_buffers(demos))]
        description = (f"geoadapt demos of task {task.name}: {demos.num_episodes} episodes, {len(demos)} timesteps"
                       + (f", goal {list(demos.goal)}" if demos.goal is not None else "")
                       + (f", seed {demos.seed}, expert noise {demos.noise}" if demos.origin is None else ""))
        tmp = root / f".geoadapt-{os.getpid()}-{secrets.token_hex(4)}"
        try:
            with datasets_root(tmp), warnings.catch_warnings():
                warnings.simplefilter("ignore")  # Minari's advice to name an author, a permalink, ...
                minari.create_dataset_from_buffers(location, buffers, env=made, eval_env=made,
                                                   algorithm_name="geoadapt demos", description=description,
                                                   data_format="hdf5")
            _move_into(tmp, root, location)
        finally:
            made.close()
            shutil.rmtree(tmp, ignore_errors=True)
        return f"{self.scheme}:{location}"


def _buffers(demos: Any) -> list[dict[str, np.ndarray]]:
    """Each episode of ``demos`` as an ``EpisodeBuffer``'s arrays: T + 1 observations (the last one the last
    step's next observation), T actions, rewards, terminations and truncations."""
    out = []
    for e in range(demos.num_episodes):
        rows = np.flatnonzero(demos.episode == e)
        out.append({"observations": np.concatenate([demos.obs[rows], demos.next_obs[rows[-1:]]]),
                    "actions": demos.actions[rows], "rewards": demos.rewards[rows],
                    "terminations": demos.terminated[rows], "truncations": demos.truncated[rows]})
    return out


@contextmanager
def datasets_root(path: Path):
    """Minari's datasets root set to ``path`` for the block (Minari finds it in ``MINARI_DATASETS_PATH``)."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def _move_into(tmp: Path, root: Path, dataset_id: str) -> None:
    """The dataset written under ``tmp`` renamed into ``root`` (one rename, refused if it exists), with its
    namespaces' metadata files where the root has none."""
    parts = Path(dataset_id).parts
    for depth in range(1, len(parts)):
        namespace = Path(*parts[:depth]) / "namespace_metadata.json"
        if (tmp / namespace).is_file() and not (root / namespace).is_file():
            (root / namespace).parent.mkdir(parents=True, exist_ok=True)
            atomic_write(root / namespace, (tmp / namespace).read_bytes())
    (root / dataset_id).parent.mkdir(parents=True, exist_ok=True)
    try:
        os.rename(tmp / dataset_id, root / dataset_id)
    except OSError as exc:
        raise DemoSourceError(f"minari:{dataset_id}: cannot be moved into {root} ({_one_line(exc)})") from None
