"""Shared fixtures: the repository's specs, and a policy trained by the real `coalition` CLI."""

from __future__ import annotations

import json
import os
import subprocess
import tomllib
from pathlib import Path

import pytest

from coalition import _native

REPO = Path(__file__).resolve().parents[2]


def spec_dict(name: str) -> dict:
    """`specs/<name>.toml` as a dict, to change a field or two in a test."""
    with open(REPO / "specs" / f"{name}.toml", "rb") as f:
        return tomllib.load(f)


def coalition_bin() -> Path:
    """The `coalition` binary: `$COALITION_BIN`, else the workspace's debug or release build."""
    if os.environ.get("COALITION_BIN"):
        return Path(os.environ["COALITION_BIN"])
    for profile in ("debug", "release"):
        p = REPO / "target" / profile / "coalition"
        if p.exists():
            return p
    raise RuntimeError("no coalition binary: run `cargo build` first or set COALITION_BIN")


@pytest.fixture(scope="session")
def trained_policy(tmp_path_factory) -> Path:
    """A policy of `specs/quick.toml` after its BC warm start and two PPO iterations."""
    spec = spec_dict("quick")
    spec.update(budget_env_steps=2 * 16 * 256, eval_interval=0, eval_episodes=1, checkpoint_interval=0)
    spec["bc"]["pretrain_updates"] = 300
    spec["dataset"]["episodes_per_scenario"] = 2
    out = tmp_path_factory.mktemp("quick")
    config = out / "spec.toml"
    config.write_text(_native.spec_toml_from_json(json.dumps(spec)))
    subprocess.run(
        [str(coalition_bin()), "train", "--config", str(config), "--out", str(out / "run"), "--quiet", "--threads", "1"],
        check=True,
        capture_output=True,
    )
    return out / "run" / "policy.safetensors"
