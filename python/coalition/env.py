"""The simulator as Gymnasium environments: `make` (one coalition, `gymnasium.Env`) and
`VecEnv` (many coalitions, `gymnasium.vector.VectorEnv`), both over the Rust `sim::VecSim`."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _native
from ._spec import SpecLike, spec_toml

ACT_DIM = 5
"""Action floats per coalition: UGV a_x, a_y; UAV a_x, a_y, a_z; each in [-1, 1]."""

_SEED_BOUND = 2**63


def _spaces(sim: _native.Sim) -> tuple[spaces.Box, spaces.Box]:
    obs = spaces.Box(-np.inf, np.inf, (sim.obs_dim,), np.float32)
    act = spaces.Box(-1.0, 1.0, (sim.act_dim,), np.float32)
    return obs, act


class _Buffers:
    """The numpy arrays the Rust simulator writes into, allocated once."""

    def __init__(self, sim: _native.Sim) -> None:
        n, d = sim.num_agents, sim.obs_dim
        self.actions = np.zeros((n, sim.act_dim), np.float32)
        self.obs = np.zeros((n, d), np.float32)
        self.final_obs = np.zeros((n, d), np.float32)
        self.rewards = np.zeros(n, np.float32)
        self.terminated = np.zeros(n, np.uint8)
        self.truncated = np.zeros(n, np.uint8)

    def step(self, sim: _native.Sim, actions: Any) -> list[dict[str, Any]]:
        self.actions[...] = actions
        return sim.step(
            self.actions, self.obs, self.rewards, self.terminated, self.truncated, self.final_obs
        )


class CoalitionEnv(gym.Env):
    """One UGV–UAV coalition in its warehouse, for a spec whose `env.coalitions` is 1.

    Observations are the trainer's raw (unnormalised) float32 vectors; actions are 5 floats
    in [-1, 1]. `reset(seed=s)` builds the world exactly as the Rust `VecSim::reset(s)` of
    one world does; `reset()` without a seed draws the next seed from `np_random`. A
    finished step's `info` holds the episode's record (`success`, `steps`,
    `episode_return`, `collisions`, …).
    """

    metadata = {"render_modes": []}

    def __init__(self, spec: SpecLike) -> None:
        self._sim = _native.Sim(spec_toml(spec), 1)
        if self._sim.coalitions != 1:
            raise ValueError(
                f"env.coalitions: make() takes a one-coalition spec (got {self._sim.coalitions});"
                " use coalition.VecEnv for several coalitions in one world"
            )
        self.observation_space, self.action_space = _spaces(self._sim)
        self._buf = _Buffers(self._sim)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        sim_seed = seed if seed is not None else int(self.np_random.integers(_SEED_BOUND))
        self._sim.reset(sim_seed, self._buf.obs)
        return self._buf.obs[0].copy(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        finished = self._buf.step(self._sim, np.reshape(action, (1, ACT_DIM)))
        terminated, truncated = bool(self._buf.terminated[0]), bool(self._buf.truncated[0])
        if finished:
            # The simulator has already begun the next episode in `obs`; a Gymnasium step
            # returns the last observation of the one that ended.
            return self._buf.final_obs[0].copy(), float(self._buf.rewards[0]), terminated, truncated, finished[0]
        return self._buf.obs[0].copy(), float(self._buf.rewards[0]), terminated, truncated, {}


def make(spec: SpecLike) -> CoalitionEnv:
    """A `gymnasium.Env` for a one-coalition spec: a path to a TOML file, TOML text or a dict."""
    return CoalitionEnv(spec)


class VecEnv(VectorEnv):
    """`num_envs` coalitions (`num_envs / env.coalitions` worlds) stepped together, the way
    the trainer sees them: agent `i` is coalition `i % coalitions` of world `i / coalitions`.

    Auto-reset is Gymnasium's `SAME_STEP` mode, as in the Rust `VecSim`: the step that ends
    an episode returns the next episode's first observation in its row, and the last one in
    `infos["final_obs"][i]`, with the episode's record in `infos["final_info"]` (each key
    with its `_key` mask). `reset(seed=s)` equals the Rust `VecSim::reset(s)` byte for byte.
    With `copy=False`, `step` and `reset` return the arrays the simulator writes into, which
    the next call overwrites.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self, spec: SpecLike, num_envs: int | None = None, seed: int | None = None, copy: bool = True
    ) -> None:
        text = spec_toml(spec)
        coalitions = _native.spec_coalitions(text)
        if num_envs is None:
            num_envs = _native.spec_num_worlds(text) * coalitions
        if num_envs < 1 or num_envs % coalitions:
            raise ValueError(
                f"num_envs: must be a positive multiple of env.coalitions = {coalitions} (got {num_envs})"
            )
        self._sim = _native.Sim(text, num_envs // coalitions)
        self._buf = _Buffers(self._sim)
        self._first_seed = seed
        self._copy = copy
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _spaces(self._sim)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)

    def _out(self, a: np.ndarray) -> np.ndarray:
        return a.copy() if self._copy else a

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise ValueError("seed: one int seeds every world (the worlds' seeds derive from it)")
        if seed is None and self._first_seed is not None:
            seed, self._first_seed = self._first_seed, None
        super().reset(seed=seed)
        sim_seed = int(seed) if seed is not None else int(self.np_random.integers(_SEED_BOUND))
        self._sim.reset(sim_seed, self._buf.obs)
        return self._out(self._buf.obs), {}

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if np.shape(actions) != self._buf.actions.shape:
            raise ValueError(f"actions: shape {np.shape(actions)}, expected {self._buf.actions.shape}")
        finished = self._buf.step(self._sim, actions)
        infos: dict[str, Any] = {}
        for record in finished:
            i = record["agent"]
            infos = self._add_info(
                infos, {"final_obs": self._buf.final_obs[i].copy(), "final_info": record}, i
            )
        return (
            self._out(self._buf.obs),
            self._out(self._buf.rewards),
            self._buf.terminated.astype(bool),
            self._buf.truncated.astype(bool),
            infos,
        )
