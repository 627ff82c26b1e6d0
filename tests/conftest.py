"""Shared fixtures: the arm model and the paper task's reference, built once per session."""

import os

# Offscreen rendering tests need the OpenGL backend chosen before mujoco is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402

from mybot_env.model import load_model  # noqa: E402
from mybot_env.reference import compute_reference  # noqa: E402
from mybot_env.task import Task  # noqa: E402


@pytest.fixture(scope="session")
def model():
    return load_model()


@pytest.fixture(scope="session")
def paper_reference(model):
    return compute_reference(model, Task.paper())
