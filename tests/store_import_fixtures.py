"""Policies made by other tools for the store-import tests: Stable-Baselines3 models (trained here, or built and
saved untrained where only the file's layout matters), VecNormalize statistics as the documented npz, TorchScript
modules written here, and hostile files whose payload would create a marker file."""

from __future__ import annotations

import builtins
import io
import warnings
import zipfile
from pathlib import Path

import numpy as np
import torch
import yaml
from torch import nn

from geoadapt.tasks import get_task

TASK = get_task("cargoal")
#: a near goal, a wide goal region and a short time limit: a policy trained for a few thousand steps reaches it
#: now and then, so the success rates compared are not all zero, and every episode is short
GOAL = (6.0, 0.0)
EVAL_ENV = {"goal_radius": 3.0, "max_episode_steps": 60}


def sb3_env():
    """The single CarGoal env SB3 trains and predicts in (the goal and evaluation parameters above)."""
    return TASK.make_env(goal=GOAL, **TASK.env_kwargs(EVAL_ENV))


def untrained_sb3(path: Path, algorithm: str = "PPO", env=None, **kwargs) -> Path:
    """An SB3 model built and saved without training: a real ``model.save`` zip, in a second."""
    import stable_baselines3

    model = getattr(stable_baselines3, algorithm)("MlpPolicy", env if env is not None else sb3_env(), seed=0,
                                                  device="cpu", verbose=0, **kwargs)
    model.save(path)
    return path


def save_obs_norm(venv, path: Path) -> Path:
    """The three lines of docs/bring_your_own.md that turn a VecNormalize into the importer's npz."""
    np.savez(path, mean=venv.obs_rms.mean, var=venv.obs_rms.var, clip=venv.clip_obs, epsilon=venv.epsilon)
    return path


class FeaturePolicy(nn.Module):
    """A policy written outside geoadapt's classes: ELU body, a linear head, its own log_std, features/head."""

    def __init__(self, seed: int = 0) -> None:
        super().__init__()
        gen = torch.Generator().manual_seed(seed)
        self.body = nn.Sequential(nn.Linear(8, 24), nn.ELU(), nn.Linear(24, 12), nn.ELU())
        self.out = nn.Linear(12, 3)
        with torch.no_grad():
            for p in self.parameters():
                p.copy_(torch.randn(p.shape, generator=gen) * 0.3)
        self.log_std = nn.Parameter(torch.full((3,), -0.7))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.out(self.body(obs / 10.0))

    @torch.jit.export
    def features(self, obs: torch.Tensor) -> torch.Tensor:
        return self.body(obs / 10.0)

    @torch.jit.export
    def head(self, h: torch.Tensor) -> torch.Tensor:
        return self.out(h)


class MeansOnly(nn.Module):
    """A module that gives action means and nothing more."""

    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(8, 16), nn.Tanh(), nn.Linear(16, 3))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


def script(module: nn.Module, path: Path) -> Path:
    """``module`` as a TorchScript file (torch marks torch.jit deprecated; the format is what is tested)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.script(module).save(str(path))
    return path


class Payload:
    """Unpickling this creates ``marker`` (what a hostile file would do with any code of its choosing)."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (builtins.open, (self.marker, "w"))


def replace_member(zip_path: Path, member: str, data: bytes, out: Path) -> Path:
    """A copy of ``zip_path`` with ``member``'s bytes replaced."""
    with zipfile.ZipFile(zip_path) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            dst.writestr(info, data if info.filename == member else src.read(info.filename))
    return out


def torch_bytes(obj) -> bytes:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()


def write_spec(path: Path, policies: list[dict], **top) -> Path:
    path.write_text(yaml.safe_dump({"task": "cargoal", "episodes": 4, "env": EVAL_ENV, **top, "policies": policies}))
    return path
