"""geoadapt's own demo files (:mod:`geoadapt.demos`' npz format) as a demo source: ``npz:PATH`` or a plain path to
one file, or to a directory of them (read in file-name order, their episodes one after another)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from geoadapt.demo_sources.base import DemoSourceError, Episode, Need, Reader, Recording, episode_of
from geoadapt.demos import DemoFileError, Demos, load_demos, save_demos
from geoadapt.tasks import Task, TaskError, get_task


def _files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if path.is_dir():
        files = sorted(p for p in path.glob("*.npz") if p.is_file())
        if not files:
            raise DemoSourceError(f"{path}: a directory with no .npz demo files")
        return files
    raise DemoSourceError(f"{path}: no such file or directory")


def _episodes(demos: Demos, where: str, task: Task) -> list[Episode]:
    """The file's episodes, each checked as every reader's are."""
    out = []
    for e in range(demos.num_episodes):
        rows = demos.episode == e
        out.append(episode_of(f"{where}: episode {e}", demos.obs[rows], demos.next_obs[rows], demos.actions[rows],
                              demos.rewards[rows], demos.terminated[rows], demos.truncated[rows], task))
    return out


def _one(values: list[Any]) -> Any:
    """The value every file has, else None."""
    return values[0] if all(v == values[0] for v in values) else None


class NpzReader(Reader):
    scheme = "npz"
    description = "a geoadapt demo .npz file, or a directory of them"

    def claims(self, path: Path) -> bool:
        return (path.is_file() and path.suffix == ".npz") or (path.is_dir() and any(path.glob("*.npz")))

    def read(self, location: str, task: Task, need: Need) -> Recording:
        path = Path(location)
        episodes: list[Episode] = []
        files: list[Demos] = []
        for file in _files(path):
            try:
                demos = load_demos(file)
                recorded = get_task(demos.task, require=False).name
            except (DemoFileError, TaskError) as exc:
                raise DemoSourceError(str(exc)) from None
            if recorded != task.name:
                raise DemoSourceError(f"{file}: recorded on task {recorded}, not task {task.name}")
            episodes += _episodes(demos, str(file), task)
            files.append(demos)
            if need.met_by(len(episodes), sum(len(ep) for ep in episodes)):
                break
        goal = _one([d.goal for d in files])
        return Recording(episodes=episodes, goal=goal, name=path.name, seed=files[0].seed,
                         frame_skip=int(_one([d.frame_skip for d in files]) or 0),
                         noise=float(_one([d.noise for d in files]) or 0.0),
                         origin={"location": str(path.resolve()), "files": str(len(files))})

    def check_writable(self, location: str) -> None:
        path = Path(location)
        parent = path.parent if str(path.parent) else Path(".")
        if path.is_dir():
            raise DemoSourceError(f"{location} is a directory")
        if not parent.is_dir():
            raise DemoSourceError(f"directory {parent} does not exist")
        if not os.access(parent, os.W_OK):
            raise DemoSourceError(f"directory {parent} is not writable")

    def write(self, demos: Demos, location: str, task: Task, env: dict[str, Any]) -> str:
        self.check_writable(location)
        return str(save_demos(demos, location))
