"""Coalition from Python: the UGV–UAV warehouse simulator as Gymnasium environments
(`make`, `VecEnv`), the demonstrations τ_E (`demonstrations`), trained policies in numpy
(`Policy`), and the training service (`Client`)."""

from .client import Client, ServiceError, pb, state_name
from .demos import demonstrations
from .env import CoalitionEnv, VecEnv, make
from .policy import Policy

__all__ = [
    "Client",
    "CoalitionEnv",
    "Policy",
    "ServiceError",
    "VecEnv",
    "demonstrations",
    "make",
    "pb",
    "state_name",
]

import gymnasium as _gym

# `gymnasium.make("Coalition-v0", spec="specs/quick.toml")` works as well as `coalition.make`.
_gym.register("Coalition-v0", entry_point="coalition.env:CoalitionEnv")
