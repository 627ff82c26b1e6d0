"""Bindings that expose no struct addresses (``MjModel._address``, ``MjData._address``) still
run everything, with one warning: ``env.step``, the rollouts of :mod:`mybot_env.dynamics` and
the DDP step MuJoCo from Python (:class:`~mybot_env.envs.step_kernels.PythonStepKernels`)
and return the compiled path's numbers, bit for bit, since both call the same C functions.

Such bindings are simulated by a :func:`mybot_env.native_step.struct_address` that raises as it
does where ``_address`` is missing.
"""

import contextlib
import warnings
from collections.abc import Iterator
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from test_step_fidelity import EPISODES, play

import mybot_env  # noqa: F401  (registers the ids)
from mybot.planning.plan import plan
from mybot_env import dynamics, native_step
from mybot_env.envs.step_kernels import PythonStepKernels, StepKernels
from mybot_env.model import load_model
from mybot_env.native_step import PythonStepWarning
from mybot_env.task import Task


def no_address(struct):
    raise RuntimeError(f"{type(struct).__name__} has no _address (simulated)")


@contextlib.contextmanager
def without_addresses() -> Iterator[list[warnings.WarningMessage]]:
    """Bindings that expose no struct addresses, in a process that has not warned yet: yields
    the warnings issued inside."""
    with pytest.MonkeyPatch.context() as patch, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        patch.setattr(native_step, "struct_address", no_address)
        patch.setattr(native_step, "_warned", False)
        yield caught


def test_one_warning_per_process_says_what_is_slower():
    compiled = gym.make("MyBotArm-v0").unwrapped
    assert type(compiled._kernels) is StepKernels
    with without_addresses() as caught:
        envs = [gym.make("MyBotArm-v0").unwrapped for _ in range(2)]
        envs[0].reset(seed=0)
        envs[0].step(np.zeros(7))
        dynamics.rollout(load_model(), envs[0].reference.initial_state, np.zeros((3, 7)))
    assert all(type(env._kernels) is PythonStepKernels for env in envs)
    (warning,) = [w for w in caught if issubclass(w.category, PythonStepWarning)]
    assert issubclass(warning.category, RuntimeWarning)
    message = str(warning.message)
    assert "has no _address" in message and "mujoco.mj_step" in message and "slower" in message


@pytest.mark.parametrize(
    ("name", "check_every_speed"),
    [(name, False) for name in sorted(EPISODES)] + [("paper", True), ("perturbed", True)],
)
def test_env_step_returns_the_compiled_numbers(name, check_every_speed):
    compiled = play(name, check_every_speed)
    with without_addresses():
        python = play(name, check_every_speed)
    assert sorted(python) == sorted(compiled)
    for key, value in compiled.items():
        np.testing.assert_array_equal(python[key], value, err_msg=key, strict=True)


def test_rollouts_return_the_compiled_states():
    model = load_model()
    rng = np.random.default_rng(0)
    x0 = gym.make("MyBotArm-v0").unwrapped.reference.initial_state
    torque_rates = rng.normal(0.0, 5.0, (30, 7))
    nominal = dynamics.rollout(model, x0, torque_rates)
    gains = rng.normal(0.0, 1.0, (30, 7, 21))
    perturbed = nominal + rng.normal(0.0, 1e-3, nominal.shape)
    perturbed[0] = x0

    def both():
        return dynamics.rollout(model, x0, torque_rates), dynamics.closed_loop_rollout(
            model, None, perturbed, torque_rates, gains, -np.full(7, 8.0), np.full(7, 8.0)
        )

    compiled_open, (compiled_states, compiled_controls) = both()
    with without_addresses():
        python_open, (python_states, python_controls) = both()
    assert np.any(np.abs(compiled_controls) == 8.0), "the bounds act"
    np.testing.assert_array_equal(python_open, compiled_open)
    np.testing.assert_array_equal(python_states, compiled_states)
    np.testing.assert_array_equal(python_controls, compiled_controls)


def test_plan_reaches_the_compiled_optimum():
    task = replace(Task.paper(), horizon=40)
    compiled = plan(task, max_iterations=5)
    with without_addresses():
        python = plan(task, max_iterations=5)
    assert compiled.cost < compiled.cost_history[0]
    assert python.cost == compiled.cost
    np.testing.assert_array_equal(python.cost_history, compiled.cost_history)
    np.testing.assert_array_equal(python.X, compiled.X)
    np.testing.assert_array_equal(python.U, compiled.U)
