"""The shipped reach policy loads, acts, and reproduces the benchmark the README shows."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mybot.agents.benchmark import benchmark_policy
from mybot.agents.policies import RunPolicy

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "experiments" / "policies" / "reach-best"
COMMITTED = ROOT / "docs" / "results" / "benchmark" / "reach-best" / "benchmark.json"


def test_shipped_policy_acts_and_reproduces_its_committed_test_scores():
    factory = RunPolicy(SHIPPED)
    policy, _ = factory()
    action, _ = policy.predict(np.zeros(74))
    assert action.shape == (7,) and np.all(np.abs(action) <= 1)
    committed = json.loads(COMMITTED.read_text())
    assert committed["policy"]["env_kwargs"]["reference_residual"] is True
    result = benchmark_policy(factory, count=3, env_kwargs=factory.env_kwargs(), progress=False)
    for task, stored in zip(result.tasks, committed["tasks"][:3], strict=True):
        assert task.seed == stored["seed"]
        assert task.ratio == pytest.approx(stored["ratio"], rel=1e-9)
        assert task.final_error == pytest.approx(stored["final_error"], rel=1e-9)
