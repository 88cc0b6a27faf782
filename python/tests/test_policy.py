"""`coalition.Policy` (numpy) against the trainer's own deterministic policy (Rust, candle)."""

from __future__ import annotations

import numpy as np
import pytest

import coalition
from coalition import _native
from conftest import REPO


def recorded_observations(policy: coalition.Policy, episodes: int = 3) -> np.ndarray:
    """Observations of the policy's own episodes on its task (what a robot would feed it)."""
    env = coalition.make(REPO / "specs" / "quick.toml")
    rows = []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        for _ in range(200):
            rows.append(obs)
            obs, _, terminated, truncated, _ = env.step(policy(obs))
            if terminated or truncated:
                break
    return np.stack(rows)


def test_numpy_policy_acts_as_the_rust_policy(trained_policy):
    policy = coalition.Policy.load(trained_policy)
    obs = recorded_observations(policy)
    ours = policy(obs)
    theirs = np.asarray(_native.reference_policy_actions(str(trained_policy), obs), np.float32)
    theirs = theirs.reshape(ours.shape)
    assert ours.shape == (len(obs), 5) and ours.dtype == np.float32
    np.testing.assert_allclose(ours, theirs, atol=1e-5, rtol=0)
    # A trained policy, not a near-zero initialisation: its actions span the bounds.
    assert np.abs(ours).max() > 0.5
    assert ours.min() >= -1.0 and ours.max() <= 1.0


def test_one_observation_gives_one_action(trained_policy):
    policy = coalition.Policy.load(trained_policy)
    obs, _ = coalition.make(REPO / "specs" / "quick.toml").reset(seed=0)
    one = policy(obs)
    assert one.shape == (5,)
    np.testing.assert_array_equal(one, policy(obs[None])[0])


def test_the_file_carries_what_a_user_needs(trained_policy):
    policy = coalition.Policy.load(trained_policy)
    assert (policy.obs_dim, policy.act_dim) == (210, 5)
    assert policy.env_config["coalitions"] == 1
    assert policy.metadata["algorithm"] == "iadrl"
    with pytest.raises(ValueError, match="last dimension"):
        policy(np.zeros(3, np.float32))


def test_other_files_are_refused(tmp_path):
    bad = tmp_path / "x.safetensors"
    bad.write_bytes(b"\x02\x00\x00\x00\x00\x00\x00\x00{}")
    with pytest.raises(ValueError, match="not a coalition policy"):
        coalition.Policy.load(bad)
    bad.write_bytes(b"abc")
    with pytest.raises(ValueError, match="not a safetensors"):
        coalition.Policy.load(bad)
