"""τ_E from Python: the demonstrations a spec trains on, as numpy arrays (for imitation
learning outside Coalition, e.g. `imitation`'s GAIL in `python/bench/sb3_baseline.py`)."""

from __future__ import annotations

import numpy as np

from . import _native
from ._spec import SpecLike, spec_toml
from .env import ACT_DIM


def demonstrations(spec: SpecLike) -> dict[str, np.ndarray]:
    """τ_E of `spec` exactly as the trainer gets it: the file named by `dataset.path`, else
    the scripted demonstrator's recording of `[dataset]` (`record`, `episodes_per_scenario`,
    `seed`). Returns ``obs`` (raw, ``[rows, obs_dim]``), ``actions`` (``[rows, 5]``, in
    [-1, 1]) and, per episode, ``episode_start``, ``episode_length`` and ``success``; an
    episode's rows are ``obs[start:start + length]``."""
    obs, actions, obs_dim, episodes = _native.demonstrations(spec_toml(spec))
    start, length, success = (np.array(c) for c in zip(*episodes)) if episodes else ([], [], [])
    return {
        "obs": np.frombuffer(obs, "<f4").reshape(-1, obs_dim),
        "actions": np.frombuffer(actions, "<f4").reshape(-1, ACT_DIM),
        "episode_start": np.asarray(start, np.int64),
        "episode_length": np.asarray(length, np.int64),
        "success": np.asarray(success, bool),
    }
