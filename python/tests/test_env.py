"""`coalition.make` and `coalition.VecEnv` against Gymnasium's checker and the Rust `VecSim`."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import coalition
from coalition import _native
from coalition._spec import spec_toml
from conftest import REPO, spec_dict


def test_make_passes_gymnasiums_env_checker():
    env = coalition.make(REPO / "specs" / "quick.toml")
    check_env(env, skip_render_check=True)
    assert env.observation_space.shape == (210,)
    assert env.action_space.shape == (5,)


def test_gymnasium_make_finds_the_registered_env():
    env = gymnasium.make("Coalition-v0", spec=str(REPO / "specs" / "quick.toml"))
    obs, _ = env.reset(seed=4)
    assert obs.shape == env.observation_space.shape


def test_an_episode_ends_with_its_record_and_the_last_observation():
    spec = spec_dict("quick")
    spec["env"]["max_steps"] = 40
    env = coalition.make(spec)
    env.reset(seed=1)
    for t in range(1, 41):
        obs, reward, terminated, truncated, info = env.step(np.array([0.6, 0.2, 0, 0, 0], np.float32))
        assert isinstance(reward, float)
        if terminated or truncated:
            break
    assert (t, truncated, terminated) == (40, True, False)
    assert info["steps"] == 40 and info["success"] is False
    assert set(info["collisions"]) == {"ugv_obstacle", "ugv_agent", "uav_obstacle", "uav_agent"}
    # The returned observation is the episode's last, not the auto-reset's first.
    first, _ = env.reset(seed=1)
    assert not np.array_equal(obs, first)


def test_a_dict_spec_is_the_same_env_as_its_toml():
    from_file = coalition.make(REPO / "specs" / "quick.toml")
    from_dict = coalition.make(spec_dict("quick"))
    a, _ = from_file.reset(seed=9)
    b, _ = from_dict.reset(seed=9)
    assert a.tobytes() == b.tobytes()


def test_bad_specs_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="env.coalitions"):
        coalition.make(REPO / "specs" / "paper.toml")
    bad = spec_dict("quick")
    bad["env"]["max_steps"] = 0
    with pytest.raises(ValueError, match="max_steps"):
        coalition.make(bad)
    with pytest.raises(ValueError, match="num_envs"):
        coalition.VecEnv(REPO / "specs" / "paper.toml", num_envs=7)
    venv = coalition.VecEnv(REPO / "specs" / "quick.toml", num_envs=2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="actions: shape"):
        venv.step(np.zeros(5, np.float32))


def test_the_vector_env_is_the_rust_vecsim_byte_for_byte():
    # Five coalitions in each of two worlds, random targets, short episodes so that the
    # auto-reset and `final_obs` are exercised many times.
    spec = spec_dict("paper-dagger")
    spec["env"]["max_steps"] = 25
    text = spec_toml(spec)
    steps, seed = 120, 77
    env = coalition.VecEnv(spec, num_envs=10, seed=seed)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.0, 1.0, (steps, env.num_envs, 5)).astype(np.float32)
    ref_obs, ref_rewards, ref_flags, ref_final = _native.reference_rollout(text, 2, seed, actions)
    d = env.single_observation_space.shape[0]
    ref_obs = np.frombuffer(ref_obs, np.float32).reshape(steps + 1, env.num_envs, d)
    ref_rewards = np.frombuffer(ref_rewards, np.float32).reshape(steps, env.num_envs)
    ref_flags = np.frombuffer(ref_flags, np.uint8).reshape(steps, env.num_envs, 2).astype(bool)
    ref_final = np.frombuffer(ref_final, np.float32).reshape(steps, env.num_envs, d)

    obs, _ = env.reset()
    assert obs.tobytes() == ref_obs[0].tobytes()
    ended = 0
    for t in range(steps):
        obs, rewards, terminated, truncated, infos = env.step(actions[t])
        assert obs.tobytes() == ref_obs[t + 1].tobytes(), f"step {t}"
        assert rewards.tobytes() == ref_rewards[t].tobytes(), f"step {t}"
        assert np.array_equal(terminated, ref_flags[t, :, 0]) and np.array_equal(truncated, ref_flags[t, :, 1])
        done = terminated | truncated
        if done.any():
            assert np.array_equal(infos["_final_obs"], done)
            for i in np.flatnonzero(done):
                assert infos["final_obs"][i].tobytes() == ref_final[t, i].tobytes()
            assert np.array_equal(infos["final_info"]["_steps"], done)
            ended += int(done.sum())
        else:
            assert infos == {}
    assert ended >= 4 * env.num_envs


def test_the_same_seed_gives_the_same_episodes_and_another_does_not():
    spec = REPO / "specs" / "paper-dagger.toml"
    a, b, c = (coalition.VecEnv(spec, num_envs=5) for _ in range(3))
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=5)
    oc, _ = c.reset(seed=6)
    assert oa.tobytes() == ob.tobytes() and oa.tobytes() != oc.tobytes()
    act = np.full((5, 5), 0.3, np.float32)
    for _ in range(20):
        assert a.step(act)[0].tobytes() == b.step(act)[0].tobytes()


def test_make_and_a_one_world_vector_env_reset_alike():
    env = coalition.make(REPO / "specs" / "quick.toml")
    venv = coalition.VecEnv(REPO / "specs" / "quick.toml", num_envs=1)
    a, _ = env.reset(seed=123)
    b, _ = venv.reset(seed=123)
    assert a.tobytes() == b[0].tobytes()


def test_without_copy_the_env_returns_its_own_buffers():
    venv = coalition.VecEnv(REPO / "specs" / "quick.toml", num_envs=2, copy=False)
    first, _ = venv.reset(seed=1)
    second, *_ = venv.step(np.zeros((2, 5), np.float32))
    assert first is second
