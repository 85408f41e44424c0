"""Demonstrations recorded by a person or another program, read into :class:`geoadapt.demos.Demos`.

A SOURCE is ``SCHEME:LOCATION`` for a registered reader (:data:`READERS`: ``minari:DATASET_ID``, ``npz:PATH``,
...), or a plain path that a reader claims (a geoadapt npz file, a directory of them, ...). One function,
:func:`load_demo_source`, reads any of them for a task:

* the reader checks every episode it reads against the task (shapes, dtypes, finite values, the env it was
  recorded on): a mismatch is one line naming the file, the episode and the field (:class:`DemoSourceError`);
* every action must lie inside the task's action box. Nothing is clipped silently: ``clip_actions`` clips the
  ones outside, and the demos' ``origin`` records how many rows it clipped;
* ``timesteps`` / ``episodes`` take the recording's first timesteps (whole episodes, the last one cut) or first
  whole episodes; asking for more than it holds is one line.

The recording is the only teacher: no expert is asked, and the goal is only what the recording names (None when
it names none). A new format is one module with a :class:`~geoadapt.demo_sources.base.Reader` and one
:func:`register` call; no other code names a format.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from geoadapt.demo_sources.base import DemoSourceError, Episode, Need, Reader, Recording
from geoadapt.demo_sources.lerobot_datasets import LeRobotReader
from geoadapt.demo_sources.minari_datasets import MinariReader
from geoadapt.demo_sources.npz_files import NpzReader
from geoadapt.demos import Demos
from geoadapt.tasks import Task, get_task

__all__ = ["DEFAULT_FORMAT", "READERS", "DemoSourceError", "Need", "Reader", "Recording", "check_form",
           "load_demo_source", "parse_source", "register", "resolve_source", "writable", "writer"]

#: The readers by scheme, in the order they are asked to claim a plain path.
READERS: dict[str, Reader] = {r.scheme: r for r in (LeRobotReader(), NpzReader(), MinariReader())}
#: The format ``geoadapt demos`` writes unless told (geoadapt's own demo file).
DEFAULT_FORMAT = NpzReader.scheme


def register(reader: Reader) -> Reader:
    """Add a reader under its ``scheme`` (a name taken by another reader is refused)."""
    if not isinstance(reader, Reader) or not getattr(reader, "scheme", ""):
        raise ValueError(f"{reader!r} is not a Reader with a scheme")
    if READERS.get(reader.scheme, reader) is not reader:
        raise ValueError(f"demo source scheme {reader.scheme!r} is already registered")
    READERS[reader.scheme] = reader
    return reader


def known_sources() -> str:
    """Every SOURCE form, for a message."""
    return "; ".join(f"{s}:LOCATION ({r.description})" for s, r in READERS.items())


def _scheme(source: str) -> tuple[Reader | None, str]:
    """``(reader, location)`` of a ``SCHEME:LOCATION`` source, ``(None, source)`` of a plain path."""
    if not isinstance(source, str) or not source.strip():
        raise DemoSourceError(f"demo source must be a non-empty string, got {source!r}")
    head, sep, rest = source.partition(":")
    if sep and head in READERS:
        if not rest:
            raise DemoSourceError(f"{source}: names no {READERS[head].description}")
        return READERS[head], rest
    return None, source


def check_form(source: str) -> None:
    """Raise :class:`DemoSourceError` unless ``source`` has a SOURCE's form (nothing is read)."""
    _scheme(source)


def parse_source(source: str) -> tuple[Reader, str]:
    """``(reader, location)`` of a SOURCE (module docstring); :class:`DemoSourceError` when none reads it. A plain
    path is checked to exist here; a scheme's location, by its reader."""
    reader, location = _scheme(source)
    if reader is not None:
        return reader, location
    path = Path(source)
    for reader in READERS.values():
        if reader.paths and reader.claims(path):
            return reader, source
    if not path.exists():
        raise DemoSourceError(f"{source}: no such file or directory")
    raise DemoSourceError(f"{source}: not a demo source that geoadapt reads (known: {known_sources()})")


def resolve_source(source: str, base: str | Path) -> str:
    """``source`` with a relative path made absolute against the directory ``base`` (a spec file's), so that it
    names the same recording from any working directory; a name (a dataset id) is left as it is."""
    reader, location = _scheme(source)
    if reader is not None:
        if not reader.paths or Path(location).is_absolute():
            return source
        return f"{reader.scheme}:{Path(base) / location}"
    return source if Path(source).is_absolute() else str(Path(base) / source)


def writer(scheme: str) -> Reader:
    """The reader that writes ``scheme`` (``geoadapt demos --format``), or a :class:`DemoSourceError`."""
    reader = READERS.get(scheme)
    if reader is None or not reader.writes:
        raise DemoSourceError(f"demos cannot be written as {scheme!r} (formats: {', '.join(writable())})")
    return reader


def writable() -> list[str]:
    """The schemes whose readers also write (``geoadapt demos --format``'s choices)."""
    return [s for s, r in READERS.items() if r.writes]


def _in_box(episodes: list[Episode], task: Task, clip: bool) -> tuple[list[Episode], list[np.ndarray]]:
    """The episodes with every action inside ``task``'s action box, and per episode the rows ``clip`` clipped; an
    action outside the box without ``clip`` is a :class:`DemoSourceError` naming the episode and the step."""
    low, high = (np.asarray(b, dtype=np.float32) for b in task.action_bounds)
    out, clipped = [], []
    for ep in episodes:
        outside = ((ep.actions < low) | (ep.actions > high)).any(axis=1)
        if outside.any() and not clip:
            step = int(np.flatnonzero(outside)[0])
            raise DemoSourceError(
                f"{ep.where}: field {ep.action_field!r} at step {step} is {ep.actions[step].tolist()}, outside task "
                f"{task.name}'s action box {low.tolist()}..{high.tolist()} (clip_actions clips such actions, and "
                "the run records that it did)")
        out.append(Episode(**{**ep.__dict__, "actions": np.clip(ep.actions, low, high)}) if outside.any() else ep)
        clipped.append(outside)
    return out, clipped


def _first(demos: Demos, need: Need, source: str) -> np.ndarray:
    """The rows of ``demos`` that ``need`` takes (its first episodes or timesteps), or a one-line error when the
    recording holds fewer."""
    held = f"{source} holds {len(demos)} timesteps in {demos.num_episodes} episode(s)"
    if need.episodes is not None:
        if need.episodes > demos.num_episodes:
            raise DemoSourceError(f"{held}; demo_episodes asks for {need.episodes}")
        return np.flatnonzero(demos.episode < need.episodes)
    if need.timesteps is not None:
        if need.timesteps > len(demos):
            raise DemoSourceError(f"{held}; demo_timesteps asks for {need.timesteps}")
        return np.arange(need.timesteps)
    return np.arange(len(demos))


def load_demo_source(source: str, task: str | Task, *, timesteps: int | None = None, episodes: int | None = None,
                     clip_actions: bool = False) -> Demos:
    """The demos of the recording ``source`` for ``task`` (module docstring): all of it, or its first ``episodes``
    whole episodes, or its first ``timesteps`` timesteps. ``clip_actions``: clip actions outside the action box
    (recorded in ``origin["clipped_actions"]``) instead of refusing them."""
    if timesteps is not None and episodes is not None:
        raise ValueError("give timesteps or episodes, not both")
    name = task if isinstance(task, str) else task.name
    task = get_task(task)
    reader, location = parse_source(source)
    need = Need(episodes=episodes, timesteps=timesteps)
    recording = reader.read(location, task, need)
    if not recording.episodes:
        raise DemoSourceError(f"{source}: holds no episodes")
    parts, clipped = _in_box(recording.episodes, task, clip_actions)
    lengths = [len(ep) for ep in parts]
    every = Demos(
        obs=np.concatenate([ep.obs for ep in parts]), actions=np.concatenate([ep.actions for ep in parts]),
        next_obs=np.concatenate([ep.next_obs for ep in parts]), rewards=np.concatenate([ep.rewards for ep in parts]),
        terminated=np.concatenate([ep.terminated for ep in parts]),
        truncated=np.concatenate([ep.truncated | _last(len(ep)) & ~ep.terminated for ep in parts]),
        episode=np.repeat(np.arange(len(parts), dtype=np.int64), lengths), goal=recording.goal, seed=recording.seed,
        frame_skip=recording.frame_skip, noise=recording.noise, task=name)
    rows = _first(every, need, source)
    demos = every.take(rows)
    origin = {"source": source, "format": reader.scheme, "name": recording.name, **recording.origin,
              "episodes": str(demos.num_episodes), "timesteps": str(len(demos)),
              "clip_actions": str(bool(clip_actions)), "clipped_actions": str(int(np.concatenate(clipped)[rows].sum()))}
    return Demos(**{**demos.__dict__, "origin": origin})


def _last(n: int) -> np.ndarray:
    """``[n]`` bools, True at the last row (an episode's end: a cut unless it terminated)."""
    return np.arange(n) == n - 1
