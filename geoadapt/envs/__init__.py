"""CarGoal environments and their Gymnasium registration (``geoadapt/CarGoal-v0``)."""

from gymnasium.envs.registration import register, registry

from geoadapt.envs.cargoal import (
    DEFAULT_FRAME_SKIP,
    MAX_EPISODE_STEPS,
    OBS_DIM,
    OBS_NAMES,
    PHYSICS_DT,
    PHYSICS_HZ,
    CarGoalEnv,
    RewardWeights,
)
from geoadapt.envs.dynamics import CarParams
from geoadapt.envs.vector import CarGoalVectorEnv

ENV_ID = "geoadapt/CarGoal-v0"

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="geoadapt.envs.cargoal:CarGoalEnv",
        vector_entry_point="geoadapt.envs.vector:CarGoalVectorEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
    )

__all__ = [
    "ENV_ID",
    "CarGoalEnv",
    "CarGoalVectorEnv",
    "CarParams",
    "RewardWeights",
    "DEFAULT_FRAME_SKIP",
    "MAX_EPISODE_STEPS",
    "OBS_DIM",
    "OBS_NAMES",
    "PHYSICS_DT",
    "PHYSICS_HZ",
]
