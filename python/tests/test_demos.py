"""`coalition.demonstrations`: τ_E as the trainer gets it, in numpy."""

from __future__ import annotations

import numpy as np
import pytest

import coalition
from conftest import spec_dict


def test_the_quick_specs_demonstrations_are_its_task_recorded_by_the_demonstrator():
    spec = spec_dict("quick")
    spec["dataset"]["episodes_per_scenario"] = 3
    d = coalition.demonstrations(spec)
    rows = d["obs"].shape[0]
    assert d["obs"].shape == (rows, coalition.make(spec).observation_space.shape[0])
    assert d["actions"].shape == (rows, 5) and d["obs"].dtype == np.float32
    assert np.all(np.abs(d["actions"]) <= 1.0)
    # Three completed episodes of the two-target task, back to back, covering every row.
    assert d["success"].tolist() == [True] * 3
    ends = d["episode_start"] + d["episode_length"]
    assert d["episode_start"][0] == 0 and ends[-1] == rows
    assert np.array_equal(d["episode_start"][1:], ends[:-1])
    # Recording is a function of the spec: the same rows again.
    again = coalition.demonstrations(spec)
    assert np.array_equal(again["obs"], d["obs"]) and np.array_equal(again["actions"], d["actions"])


def test_a_missing_dataset_file_is_named():
    spec = spec_dict("quick")
    spec["dataset"] = {"path": "/nonexistent/tau_e.coaldemo"}
    with pytest.raises(ValueError, match="dataset.path /nonexistent/tau_e.coaldemo"):
        coalition.demonstrations(spec)
