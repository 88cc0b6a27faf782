"""`coalition.Client` against a real `coalition serve` (its own data directory, one worker):
submit a TOML spec, watch it to the end, read the metrics, download the policy and act."""

from __future__ import annotations

import numpy as np
import pytest

import coalition
from conftest import REPO, small_quick_spec


def test_a_toml_spec_trains_to_a_policy_that_acts(server, tmp_path):
    address, _, key = server
    with coalition.Client(address, key) as c:
        e = c.submit(small_quick_spec(), tags=["python"])
        assert coalition.state_name(e) in ("queued", "running") and e.name == "py-client"
        kinds, steps = [], []
        for event in c.watch(e.id):
            kind = event.WhichOneof("event")
            kinds.append(kind)
            if kind == "metrics":
                steps.extend(p.step for p in event.metrics.points)
        assert kinds[0] == "experiment" and "metrics" in kinds and "checkpoint" in kinds
        done = c.wait(e.id)
        assert coalition.state_name(done) == "succeeded", done.error
        assert done.env_steps == 2 * 16 * 256
        assert e.id in [x.id for x in c.list(state="succeeded")]
        (full,) = [x for x in c.list() if x.id == e.id]
        (row,) = [x for x in c.list(spec=False) if x.id == e.id]
        assert full.spec_toml and full.HasField("spec")
        assert not row.spec_toml and not row.HasField("spec") and row.env_steps == full.env_steps

        m = c.metrics(e.id, keys=["charts/completion_rate"])
        series = m["charts/completion_rate"]
        assert series["step"].dtype == np.uint64 and len(series["step"]) == len(series["value"]) >= 1
        assert np.all(np.diff(series["step"].astype(np.int64)) > 0)

        out = tmp_path / "policy.safetensors"
        sha = c.download_policy(e.id, out)
        assert len(sha) == 64 and out.stat().st_size > 0
        onnx = tmp_path / "policy.onnx"
        assert c.download_policy(e.id, onnx, format="onnx") != sha
        # An ended run's latest checkpoint as a policy (what a cancelled run leaves).
        from_ckpt = tmp_path / "from-checkpoint.safetensors"
        assert len(c.download_policy(e.id, from_ckpt, source="checkpoint")) == 64
        assert coalition.Policy.load(from_ckpt).obs_dim == coalition.Policy.load(out).obs_dim

    policy = coalition.Policy.load(out)
    env = coalition.make(REPO / "specs" / "quick.toml")
    obs, info = env.reset(seed=0)
    while "steps" not in info:
        obs, _, _, _, info = env.step(policy(obs))
    assert info["steps"] >= 1


def test_refusals_name_the_field(server):
    address, _, key = server
    with coalition.Client(address, key) as c:
        bad = small_quick_spec()
        bad["env"]["coalitions"] = 0
        with pytest.raises(coalition.ServiceError, match="env.coalitions") as e:
            c.submit(bad)
        assert e.value.code == "INVALID_ARGUMENT"
        with pytest.raises(coalition.ServiceError) as e:
            c.get("exp_nope")
        assert e.value.code == "NOT_FOUND"
        with pytest.raises(ValueError, match="state: one of"):
            c.list(state="done")
    with coalition.Client(address, "coal_wrong") as c, pytest.raises(coalition.ServiceError) as e:
        c.list()
    assert e.value.code == "UNAUTHENTICATED"
