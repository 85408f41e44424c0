"""A trial's files: the adapter's own state, its config and results, the demos as a dataset, and one episode."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image

from geoadapt.artifacts import DATASET_FILE, MODEL_FILE, demo_dataset, model_description
from geoadapt.demos import Demos
from geoadapt.evaluation import evaluate
from geoadapt.files import atomic_open
from geoadapt.results import TrialResult
from geoadapt.tasks import DEFAULT_TASK, Task, get_task
from geoadapt.trial.config import TrialConfig

#: A trial's artifacts (:func:`write_artifacts`), which :mod:`geoadapt.loading` reads back.
ADAPTER_FILE, CONFIG_FILE = "adapter.npz", "config.json"



def render_episode(actor: Any, goal: tuple[float, ...], seed: int = 10_000, max_frames: int = 400,
                   task: str | Task = DEFAULT_TASK, **env_kwargs: Any) -> list:
    """One deterministic evaluation episode (the first evaluation car's start) as RGB frames (none: the task does
    not render)."""
    env = get_task(task).make_render_env(goal, **env_kwargs)
    if env is None:
        return []
    obs, _ = env.reset(seed=seed)
    if hasattr(actor, "reset"):
        actor.reset(np.ones(1, dtype=bool))
    frames = [env.render()]
    with torch.no_grad():
        for _ in range(max_frames):
            action = actor.act(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))[0].numpy()
            obs, _, terminated, truncated, _ = env.step(action)
            frames.append(env.render())
            if terminated or truncated:
                break
    env.close()
    return frames


def demo_description(config: TrialConfig, demos: Demos) -> tuple[dict[str, Any], str]:
    """``(source, name)`` of the trial's demo set for ``dataset.json``: a recording's origin (its source, format,
    location, size, clipped actions) named by the recording, or how the task's expert made them."""
    if demos.origin is not None:
        return {"task": config.task, **demos.origin, **({"goal": list(demos.goal)} if demos.goal else {})}, \
            demos.origin["name"]
    return {"generator": "geoadapt.demos.generate_demos", "task": config.task, "goal": list(config.goal),
            "seed": demos.seed, "noise": demos.noise, "episodes": demos.num_episodes, "timesteps": len(demos),
            "expert": config.task_spec.expert_id(config.env_kwargs),
            **{f"env.{k}": v for k, v in config.env_kwargs.items()}}, "demos"


def write_artifacts(directory: Path, config: TrialConfig, result: TrialResult, adapter: Any,
                    demos: Demos | None = None) -> None:
    """adapter.npz (the adapter's own state), config.json (config, metrics, info), model.json (what a model of the
    adapter needs beyond those two: :mod:`geoadapt.artifacts`), dataset.json (the demos described), episode.gif and
    trajectory.json (the (x, y) path of that same first evaluation episode), each written atomically. All plain
    files: the tracking layer assembles the MLflow model from them (:mod:`geoadapt.mlflow`)."""
    directory.mkdir(parents=True, exist_ok=True)
    with atomic_open(directory / ADAPTER_FILE, "wb") as f:
        np.savez(f, **result.adapter_state)
    doc = {"config": config.model_dump(mode="json"), "metrics": result.metrics, "info": result.info}
    with atomic_open(directory / CONFIG_FILE) as f:
        json.dump(doc, f, indent=2, default=str)
    model = model_description(config.task_spec, str(Path(config.store).resolve()),
                              {"task": config.task, "target_class": config.target_class,
                               "optimiser": config.optimiser, "seed": config.seed, "goal": list(config.goal)})
    with atomic_open(directory / MODEL_FILE) as f:
        json.dump(model, f, indent=2)
    if demos is not None:
        with atomic_open(directory / DATASET_FILE) as f:
            json.dump(demo_dataset(demos.obs, demos.actions, *demo_description(config, demos)), f)
    if not config.goal:  # a recording's trial with no goal: nothing to drive to, no episode to draw
        return
    path = evaluate(adapter, config.goal, episodes=1, record_trajectory=True, task=config.task,
                    **config.eval_kwargs)["trajectory"]
    with atomic_open(directory / "trajectory.json") as f:
        json.dump(path, f)
    frames = render_episode(adapter, config.goal, task=config.task, **config.eval_kwargs)
    if not frames:
        return
    images = [Image.fromarray(np.asarray(fr)) for fr in frames[::2]]
    with atomic_open(directory / "episode.gif", "wb") as f:
        images[0].save(f, format="GIF", save_all=True, append_images=images[1:], duration=80, loop=0)

