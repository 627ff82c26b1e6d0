"""Shared fixtures: the arm model and the paper task's reference, built once per session."""

import pytest

from mybot_env.model import load_model
from mybot_env.reference import compute_reference
from mybot_env.task import Task


@pytest.fixture(scope="session")
def model():
    return load_model()


@pytest.fixture(scope="session")
def paper_reference(model):
    return compute_reference(model, Task.paper())
