"""Coalition from Python: the UGV–UAV warehouse simulator as Gymnasium environments
(`make`, `VecEnv`) and trained policies in numpy (`Policy`)."""

from .env import CoalitionEnv, VecEnv, make
from .policy import Policy

__all__ = ["CoalitionEnv", "Policy", "VecEnv", "make"]

import gymnasium as _gym

# `gymnasium.make("Coalition-v0", spec="specs/quick.toml")` works as well as `coalition.make`.
_gym.register("Coalition-v0", entry_point="coalition.env:CoalitionEnv")
