"""Shared fixtures: the repository's specs, a policy trained by the real `coalition` CLI, and a
real `coalition serve`."""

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


def small_quick_spec(name: str = "py-client") -> dict:
    """`specs/quick.toml` cut to a few seconds of training, evaluated and checkpointed every
    iteration."""
    spec = spec_dict("quick")
    spec.update(name=name, budget_env_steps=2 * 16 * 256, eval_interval=1, eval_episodes=1, checkpoint_interval=1)
    spec["bc"]["pretrain_updates"] = 200
    spec["dataset"]["episodes_per_scenario"] = 2
    return spec


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    """A server on free loopback ports with one local worker: its gRPC address (a URL), its
    HTTP address (host:port) and a tenant's key."""
    data = tmp_path_factory.mktemp("serve")
    made = subprocess.run(
        [str(coalition_bin()), "tenant", "create", "py", "--data", str(data), "--json"],
        check=True, capture_output=True, text=True,
    )
    key = json.loads(made.stdout)["key"]
    proc = subprocess.Popen(
        [str(coalition_bin()), "serve", "--data", str(data), "--grpc-addr", "127.0.0.1:0",
         "--http-addr", "127.0.0.1:0", "--workers", "1", "--threads", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )
    try:
        listening = json.loads(proc.stdout.readline())
        assert listening["event"] == "listening"
        yield f"http://{listening['grpc']}", listening["http"], key
    finally:
        proc.terminate()
        proc.wait(timeout=30)
