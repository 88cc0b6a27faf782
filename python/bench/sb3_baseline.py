#!/usr/bin/env python3
"""Stable-Baselines3's PPO and `imitation`'s GAIL (SB3 PPO as its generator, our τ_E) on
Coalition's own simulator, with a spec's task, budget and hyper-parameters: the baseline
BENCHMARKS.md sets `coalition bench train`'s trainer beside.

    python python/bench/sb3_baseline.py --spec specs/quick.toml --algorithm ppo --seed 1 --json

Prints one JSON object: env steps/s over the run, wall seconds to ≥ 95 % training completion
(over the episodes of the last 5 rollouts, as `coalition bench train` counts it; null if never),
training completion over the last 20 % of rollouts, and the final deterministic completion
over 20 episodes on seed 999 (what `coalition eval --episodes 20 --seed 999` reports).

Needs torch, `stable-baselines3` and `imitation` (`pip install stable-baselines3 imitation`),
and the `coalition` package (`pip install ./python`). Neither CI nor the tests run it.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import deque
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

import coalition
from coalition import _native
from coalition._spec import spec_toml
from coalition.env import _Buffers, _spaces

COMPLETION_TARGET = 0.95
WINDOW_ROLLOUTS = 5


class CoalitionVecEnv(VecEnv):
    """Every coalition of a spec's worlds as one SB3 `VecEnv` over the Rust simulator. SB3
    auto-resets as `VecSim` does: the step that ends an episode returns the next episode's
    first observation, the last one in `infos[i]["terminal_observation"]`."""

    def __init__(self, text: str, num_worlds: int, seed: int) -> None:
        self.sim = _native.Sim(text, num_worlds)
        self.buf = _Buffers(self.sim)
        super().__init__(self.sim.num_agents, *_spaces(self.sim))
        self.next_seed = seed
        self.actions = np.zeros((self.num_envs, self.sim.act_dim), np.float32)

    def reset(self) -> np.ndarray:
        self.sim.reset(self.next_seed, self.buf.obs)
        self.next_seed += 1
        return self.buf.obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self.actions = np.clip(actions, -1.0, 1.0)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        finished = self.buf.step(self.sim, self.actions)
        terminated = self.buf.terminated.astype(bool)
        truncated = self.buf.truncated.astype(bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for record in finished:
            i = record["agent"]
            infos[i] = {
                "terminal_observation": self.buf.final_obs[i].copy(),
                "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                "success": bool(record["success"]),
                "episode": {"r": float(record["episode_return"]), "l": int(record["steps"])},
            }
        return self.buf.obs.copy(), self.buf.rewards.copy(), terminated | truncated, infos

    def close(self) -> None:
        pass

    def get_attr(self, name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, name)] * len(self._get_indices(indices))

    def set_attr(self, name: str, value: Any, indices: Any = None) -> None:
        setattr(self, name, value)

    def env_method(self, name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
        return [None] * len(self._get_indices(indices))

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(self._get_indices(indices))

    def seed(self, seed: int | None = None) -> list[int | None]:
        if seed is not None:
            self.next_seed = seed
        return [seed] * self.num_envs


class Completion(BaseCallback):
    """Training completion per rollout, and the wall time at which the mean completion of
    the last `WINDOW_ROLLOUTS` rollouts with episodes first reaches `COMPLETION_TARGET`
    (`coalition bench train`'s definition)."""

    def __init__(self, start: float) -> None:
        super().__init__()
        self.start, self.rollout, self.per_rollout = start, [], []
        self.window: deque[float] = deque(maxlen=WINDOW_ROLLOUTS)
        self.time_to_target: float | None = None
        self.steps_to_target: int | None = None

    def _on_step(self) -> bool:
        self.rollout.extend(i["success"] for i in self.locals["infos"] if "success" in i)
        return True

    def _on_rollout_end(self) -> None:
        rate = float(np.mean(self.rollout)) if self.rollout else np.nan
        self.per_rollout.append(rate)
        if self.rollout:
            self.window.append(rate)
        full = len(self.window) == WINDOW_ROLLOUTS
        if self.time_to_target is None and full and np.mean(self.window) >= COMPLETION_TARGET:
            self.time_to_target = time.perf_counter() - self.start
            self.steps_to_target = self.num_timesteps
        self.rollout = []


def evaluate(model: PPO, norm: VecNormalize, text: str, episodes: int, seed: int) -> dict[str, float]:
    """Deterministic completion and mean length over `episodes` one-coalition episodes."""
    env = CoalitionVecEnv(text, 1, seed)
    done_eps: list[dict[str, Any]] = []
    obs = env.reset()
    while len(done_eps) < episodes * env.num_envs:
        action, _ = model.predict(norm.normalize_obs(obs), deterministic=True)
        env.step_async(action)
        obs, _, _, infos = env.step_wait()
        done_eps.extend(i for i in infos if "success" in i)
    done_eps = done_eps[: episodes * env.num_envs]
    return {
        "completion_rate": float(np.mean([e["success"] for e in done_eps])),
        "mean_steps": float(np.mean([e["episode"]["l"] for e in done_eps])),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spec", default="specs/quick.toml")
    ap.add_argument("--algorithm", choices=["ppo", "gail"], default="ppo")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--budget", type=int, help="env steps (default: the spec's budget_env_steps)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()

    torch.set_num_threads(a.threads)
    text = spec_toml(a.spec)
    cfg = json.loads(_native.resolved_spec_json(text))
    p, nets = cfg["ppo"], cfg["networks"]
    budget = a.budget or cfg["budget_env_steps"]
    raw = CoalitionVecEnv(text, cfg["num_worlds"], a.seed)
    # The trainer normalises observations and scales rewards by the return's deviation.
    venv = VecNormalize(raw, norm_obs=True, norm_reward=p["norm_reward"], clip_obs=p["obs_clip"], gamma=p["gamma"])
    n_steps = p["rollout_steps"]
    policy_kwargs = {
        "net_arch": {
            "pi": [nets["policy"]["units"]] * nets["policy"]["layers"],
            "vf": [nets["critic"]["units"]] * nets["critic"]["layers"],
        },
        "activation_fn": torch.nn.Tanh,
        "log_std_init": p["init_log_std"],
    }
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=n_steps * raw.num_envs // p["num_minibatches"],
        n_epochs=p["update_epochs"],
        learning_rate=p["learning_rate"],
        gamma=p["gamma"],
        gae_lambda=p["gae_lambda"],
        clip_range=p["clip_coef"],
        clip_range_vf=p["vf_clip_coef"] or None,
        ent_coef=p["ent_coef"],
        vf_coef=p["vf_coef"],
        max_grad_norm=p["max_grad_norm"],
        normalize_advantage=p["norm_adv"],
        policy_kwargs=policy_kwargs,
        seed=a.seed,
        device="cpu",
        verbose=0,
    )
    start = time.perf_counter()
    cb = Completion(start)
    if a.algorithm == "ppo":
        model.learn(total_timesteps=budget, callback=cb)
    else:
        train_gail(model, venv, text, cfg, budget, a.seed, cb)
    wall = time.perf_counter() - start
    last = cb.per_rollout[int(len(cb.per_rollout) * 0.8) :]
    out = {
        "baseline": "sb3 ppo" if a.algorithm == "ppo" else "imitation gail (sb3 ppo generator)",
        "spec": a.spec,
        "seed": a.seed,
        "env_steps": model.num_timesteps,
        "wall_s": wall,
        "env_steps_per_s": model.num_timesteps / wall,
        "seconds_to_95": cb.time_to_target,
        "env_steps_to_95": cb.steps_to_target,
        "rollouts": len(cb.per_rollout),
        "training_completion_last_20pct": float(np.nanmean(last)) if np.isfinite(last).any() else None,
        "eval": evaluate(model, venv, text, 20, 999),
        "torch_threads": a.threads,
        "versions": {"torch": torch.__version__, "sb3": __import__("stable_baselines3").__version__},
    }
    print(json.dumps(out) if a.json else json.dumps(out, indent=2))


def train_gail(model: PPO, venv: VecNormalize, text: str, cfg: dict, budget: int, seed: int, cb: Completion) -> None:
    """`imitation`'s GAIL: its discriminator (2 × the spec's units, tanh) on our τ_E, the
    generator `model` trained on the imitation reward alone (GAIL, β = 1)."""
    from imitation.algorithms.adversarial.gail import GAIL
    from imitation.data.types import Transitions
    from imitation.rewards.reward_nets import BasicRewardNet
    from imitation.util.networks import RunningNorm

    d = coalition.demonstrations(text)
    obs, acts = d["obs"], d["actions"]
    next_obs, dones = np.empty_like(obs), np.zeros(len(obs), bool)
    for s, n in zip(d["episode_start"], d["episode_length"]):
        next_obs[s : s + n - 1] = obs[s + 1 : s + n]
        next_obs[s + n - 1] = obs[s + n - 1]
        dones[s + n - 1] = True
    demos = Transitions(obs=obs, acts=acts, infos=np.array([{}] * len(obs)), next_obs=next_obs, dones=dones)
    disc = cfg["networks"]["discriminator"]
    reward_net = BasicRewardNet(
        venv.observation_space,
        venv.action_space,
        normalize_input_layer=RunningNorm,
        hid_sizes=[disc["units"]] * disc["layers"],
    )
    gail = GAIL(
        demonstrations=demos,
        demo_batch_size=min(1024, len(obs)),
        gen_replay_buffer_capacity=model.n_steps * venv.num_envs,
        n_disc_updates_per_round=cfg["discriminator"]["update_epochs"],
        venv=venv,
        gen_algo=model,
        reward_net=reward_net,
        allow_variable_horizon=True,
    )
    gail.gen_callback = cb
    gail.train(budget)


if __name__ == "__main__":
    main()
