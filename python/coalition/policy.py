"""A trained policy file (`policy.safetensors`, format `coalition-policy/1`) run in numpy.

The file holds PyTorch-layout linear layers `policy.{i}.weight` `[out, in]` and
`policy.{i}.bias`, the observation normaliser `obs_norm.mean` / `obs_norm.var`, and metadata
(`obs_clip`, `hidden`, `activation`, `env_config`, …). The deterministic action is
``clip(mlp(clip((obs - mean) / sqrt(var + 1e-8), -c, c)), -1, 1)`` with tanh after every
hidden layer, exactly the Rust `rl::policy` (the normaliser in float64, as there).
"""

from __future__ import annotations

import json
import os
import struct
from typing import Any

import numpy as np

FORMAT = "coalition-policy/1"
NORM_EPS = 1e-8
_DTYPES = {"F32": np.float32, "F64": np.float64}


def _read_safetensors(path: str | os.PathLike[str]) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Tensors and metadata of a safetensors file (8-byte header length, JSON header, data)."""
    with open(path, "rb") as f:
        raw = f.read()
    if len(raw) < 8:
        raise ValueError(f"{path}: not a safetensors file (too short)")
    (n,) = struct.unpack("<Q", raw[:8])
    if 8 + n > len(raw):
        raise ValueError(f"{path}: not a safetensors file (header runs past the end)")
    header = json.loads(raw[8 : 8 + n])
    data = memoryview(raw)[8 + n :]
    metadata = header.pop("__metadata__", {}) or {}
    tensors = {}
    for name, t in header.items():
        dtype = _DTYPES.get(t["dtype"])
        if dtype is None:
            raise ValueError(f"{path}: tensor {name} has dtype {t['dtype']} (expected F32)")
        start, end = t["data_offsets"]
        tensors[name] = np.frombuffer(data[start:end], dtype=dtype).reshape(t["shape"])
    return tensors, metadata


class Policy:
    """The deterministic policy of a `policy.safetensors` file: ``policy(obs) -> action``.

    `obs` is one raw observation `[obs_dim]` or a batch `[N, obs_dim]` (what `coalition.make`
    returns); the action has the matching shape, float32 in [-1, 1].
    """

    def __init__(self, tensors: dict[str, np.ndarray], metadata: dict[str, str]) -> None:
        if metadata.get("format") != FORMAT:
            raise ValueError(f"not a coalition policy file (metadata format {metadata.get('format')!r})")
        self.metadata = metadata
        self.obs_dim = int(metadata["obs_dim"])
        self.act_dim = int(metadata["act_dim"])
        self.obs_clip = float(metadata.get("obs_clip", 10.0))
        self.env_config: dict[str, Any] = json.loads(metadata.get("env_config", "{}"))
        layers = len(json.loads(metadata["hidden"])) + 1
        # `x @ W.T` of the file's [out, in] layout, stored transposed once.
        self._layers = [
            (np.ascontiguousarray(tensors[f"policy.{i}.weight"].T, dtype=np.float32),
             np.asarray(tensors[f"policy.{i}.bias"], dtype=np.float32))
            for i in range(layers)
        ]
        self.log_std = np.asarray(tensors["policy.log_std"], dtype=np.float32)
        self._mean = tensors["obs_norm.mean"].astype(np.float64)
        self._scale = 1.0 / np.sqrt(tensors["obs_norm.var"].astype(np.float64) + NORM_EPS)
        if self._mean.shape != (self.obs_dim,):
            raise ValueError(f"obs_norm.mean has shape {self._mean.shape}, expected ({self.obs_dim},)")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "Policy":
        """Reads a policy file written by `coalition train` or downloaded from the service."""
        return cls(*_read_safetensors(path))

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """The network's input: the stored normaliser applied to raw observations."""
        z = (np.asarray(obs, dtype=np.float32).astype(np.float64) - self._mean) * self._scale
        return np.clip(z, -self.obs_clip, self.obs_clip).astype(np.float32)

    def mean(self, obs: np.ndarray) -> np.ndarray:
        """The action means μ(obs), unbounded."""
        h = self.normalize(obs)
        last = len(self._layers) - 1
        for i, (w, b) in enumerate(self._layers):
            h = h @ w + b
            if i != last:
                h = np.tanh(h)
        return h

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"obs: last dimension {obs.shape[-1]}, the policy takes {self.obs_dim}")
        return np.clip(self.mean(obs), -1.0, 1.0).astype(np.float32)
