"""`coalition export --onnx` run by onnxruntime against the trainer's own deterministic policy."""

from __future__ import annotations

import subprocess

import numpy as np
import onnxruntime as ort

import coalition
from coalition import _native
from conftest import coalition_bin
from test_policy import recorded_observations


def test_the_onnx_model_acts_as_the_rust_policy(trained_policy, tmp_path):
    model = tmp_path / "policy.onnx"
    subprocess.run(
        [str(coalition_bin()), "export", "--onnx", "--policy", str(trained_policy), "-o", str(model)],
        check=True,
        capture_output=True,
    )
    session = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    (inp,), (out,) = session.get_inputs(), session.get_outputs()
    assert (inp.name, inp.shape[1], inp.type) == ("obs", 210, "tensor(float)")
    assert (out.name, out.shape[1]) == ("action", 5)

    obs = recorded_observations(coalition.Policy.load(trained_policy))
    (ours,) = session.run(["action"], {"obs": obs})
    theirs = np.asarray(_native.reference_policy_actions(str(trained_policy), obs), np.float32)
    np.testing.assert_allclose(ours, theirs.reshape(ours.shape), atol=1e-5, rtol=0)
    assert np.abs(ours).max() > 0.5
    # The policy file's metadata travels with the model.
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["format"] == "coalition-policy/1" and "env_config" in meta
