"""LeRobot v3 dataset directories as a demo source: ``lerobot:DIR`` or a plain path to a directory with
``meta/info.json``. Only the state and action columns are read (``observation.state``, ``action``,
``episode_index``, ``frame_index``; ``next.reward`` and ``next.success`` where recorded), with pyarrow, from the
parquet files under ``data/``; no video, and no LeRobot install.

A LeRobot frame holds the state an action was chosen on; the next state is the episode's next frame (its last
frame's next state is its own: the recording stops there). An episode terminates (the state evidence's end at
success) at its last frame only where ``next.success`` says so; otherwise it is a cut. A LeRobot dataset names no
goal.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from geoadapt.demo_sources.base import DemoSourceError, Episode, Need, Reader, Recording, episode_of
from geoadapt.tasks import Task

STATE, ACTION, EPISODE, FRAME = "observation.state", "action", "episode_index", "frame_index"
OPTIONAL = ("next.reward", "next.success")


def _info(root: Path) -> dict[str, Any]:
    try:
        info = json.loads((root / "meta" / "info.json").read_text())
    except (OSError, ValueError) as exc:
        raise DemoSourceError(f"{root}: not a readable LeRobot dataset (meta/info.json: {exc})") from None
    if not isinstance(info, dict):
        raise DemoSourceError(f"{root}: meta/info.json is not a mapping")
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise DemoSourceError(f"{root}: a LeRobot dataset of codebase_version {version or 'unknown'!s}; geoadapt "
                              "reads v3.x")
    return info


def _check_features(info: dict[str, Any], task: Task, root: Path) -> None:
    features = info.get("features") if isinstance(info.get("features"), dict) else {}
    for name, dim in ((STATE, task.obs_dim), (ACTION, task.act_dim)):
        feature = features.get(name)
        if not isinstance(feature, dict):
            raise DemoSourceError(f"{root}: meta/info.json: no feature {name!r}")
        if list(feature.get("shape", [])) != [dim]:
            raise DemoSourceError(f"{root}: meta/info.json: feature {name!r} has shape {feature.get('shape')}, "
                                  f"expected [{dim}] for task {task.name}")


def _matrix(table: Any, name: str, width: int, where: str) -> np.ndarray:
    """A list column as ``[rows, width]`` (its values as they are: the checks cast and judge them)."""
    column = table.column(name).combine_chunks()
    try:
        values = column.flatten().to_numpy(zero_copy_only=False)
    except Exception as exc:
        raise DemoSourceError(f"{where}: column {name!r} is not a list of numbers ({exc})") from None
    if len(values) != len(column) * width:
        raise DemoSourceError(f"{where}: column {name!r} holds {len(values)} numbers for {len(column)} frames, "
                              f"expected {width} per frame")
    return values.reshape(len(column), width)


def _read_file(file: Path, task: Task) -> dict[str, np.ndarray]:
    import pyarrow.parquet as pq

    try:
        schema = pq.read_schema(file)
        columns = [STATE, ACTION, EPISODE, FRAME] + [c for c in OPTIONAL if c in schema.names]
        missing = [c for c in columns if c not in schema.names]
        if missing:
            raise DemoSourceError(f"{file}: no column {missing[0]!r}")
        table = pq.read_table(file, columns=columns)
    except DemoSourceError:
        raise
    except Exception as exc:  # a truncated or corrupt parquet file: pyarrow's error, on one line
        raise DemoSourceError(f"{file}: not a readable parquet file ({' '.join(str(exc).split())[:200]})") from None
    out = {STATE: _matrix(table, STATE, task.obs_dim, str(file)), ACTION: _matrix(table, ACTION, task.act_dim,
                                                                                  str(file))}
    for name in (EPISODE, FRAME, *[c for c in OPTIONAL if c in table.column_names]):
        out[name] = np.asarray(table.column(name).combine_chunks().to_numpy(zero_copy_only=False)).reshape(-1)
    return out


class LeRobotReader(Reader):
    scheme = "lerobot"
    description = "a LeRobot v3 dataset directory (its state and action columns)"

    def claims(self, path: Path) -> bool:
        return path.is_dir() and (path / "meta" / "info.json").is_file()

    def read(self, location: str, task: Task, need: Need) -> Recording:
        root = Path(location)
        if not root.is_dir():
            raise DemoSourceError(f"{root}: no such directory")
        info = _info(root)
        _check_features(info, task, root)
        files = sorted((root / "data").glob("chunk-*/*.parquet"))
        if not files:
            raise DemoSourceError(f"{root}: no parquet files under data/")
        episodes: list[Episode] = []
        for file in files:
            episodes += self._episodes(_read_file(file, task), f"{root} ({file.relative_to(root)})", task)
            if need.met_by(len(episodes), sum(len(e) for e in episodes)):
                break
        return Recording(episodes=episodes, goal=None, name=root.name,
                         origin={"location": str(root.resolve()), "codebase_version": str(info["codebase_version"]),
                                 "fps": str(info.get("fps"))})

    def _episodes(self, cols: dict[str, np.ndarray], where: str, task: Task) -> list[Episode]:
        order = np.lexsort((cols[FRAME], cols[EPISODE]))
        index = cols[EPISODE][order]
        out = []
        for e in np.unique(index):
            rows = order[index == e]
            state, n = cols[STATE][rows], len(rows)
            last = np.arange(n) == n - 1
            success = cols["next.success"][rows].astype(bool) & last if "next.success" in cols else np.zeros(n, bool)
            out.append(episode_of(f"{where}: episode {int(e)}", state, np.concatenate([state[1:], state[-1:]]),
                                  cols[ACTION][rows], cols["next.reward"][rows] if "next.reward" in cols else None,
                                  success, last & ~success, task,
                                  {"obs": STATE, "next_obs": STATE, "actions": ACTION, "rewards": "next.reward",
                                   "terminated": "next.success", "truncated": EPISODE}))
        return out
