"""Planning on a perturbed plant: plan() on ``env.unwrapped.plant_model`` with the env's nominal
reference and start state gives controls whose return through the perturbed env's ``step`` is
minus the planned J, with the derivative provider chosen for the model by itself."""

import gymnasium as gym
import numpy as np
import pytest

import mybot_env  # noqa: F401  (registers the ids)
from mybot.planning.analytic_derivatives import AnalyticRK4Provider
from mybot.planning.derivatives import FiniteDifferenceProvider
from mybot.planning.plan import plan
from mybot.planning.presets import default_provider, preset_provider
from mybot.planning.problem import MyBotProblem
from mybot_env.envs.perturbed_plant import PlantPerturbation

SCALED = PlantPerturbation(mass_scale=0.2, inertia_scale=0.2, com_offset=0.01)
DAMPED = PlantPerturbation(damping=(0.8, 0.6, 0.5, 0.4, 0.2, 0.1, 0.05))
ROUGH = PlantPerturbation(frictionloss=0.5)
FRICTION_REPLAY_GAP = 1e-12
"""Relative |replayed J - planned J| allowed on the friction plant: the solver's rollouts are
MuJoCo's constrained step, as the env's (the gap measured is round-off)."""


def perturbed_env(plant: PlantPerturbation):
    env = gym.make("mybot_env:MyBotArm-v0", plant=plant)
    env.reset(seed=0)
    return env


def replayed_cost(env, controls: np.ndarray) -> tuple[float, np.ndarray]:
    """Minus the return of ``controls`` through ``env.step`` from a reset, and the states."""
    env.reset(seed=0)
    unwrapped = env.unwrapped
    states, total = [unwrapped.state], 0.0
    for u in controls:
        action = unwrapped.action_from_torque_rate(u)
        assert np.all(np.abs(action) <= 1), "the plan must pass the action bound unclipped"
        total -= env.step(action)[1]
        states.append(unwrapped.state)
    return total, np.array(states)


def plan_for(env):
    unwrapped = env.unwrapped
    return plan(
        unwrapped.task,
        model=unwrapped.plant_model,
        reference=unwrapped.reference,
        initial_state=unwrapped.state,
    )


@pytest.mark.parametrize("plant", [SCALED, DAMPED], ids=["scaled", "damped"])
def test_plan_on_a_smooth_plant_replays_exactly(plant):
    env = perturbed_env(plant)
    model = env.unwrapped.plant_model
    assert isinstance(default_provider(model), AnalyticRK4Provider)
    result = plan_for(env)
    cost, states = replayed_cost(env, result.U)
    np.testing.assert_allclose(states, result.X, rtol=0, atol=1e-12)
    assert cost == pytest.approx(result.cost, rel=1e-9)
    assert result.cost < result.cost_history[0]


def test_plan_on_a_friction_plant_takes_mujocos_differences_and_replays():
    env = perturbed_env(ROUGH)
    model = env.unwrapped.plant_model
    assert isinstance(default_provider(model), FiniteDifferenceProvider)
    assert isinstance(preset_provider(model, "default"), FiniteDifferenceProvider)
    assert isinstance(
        MyBotProblem(model, env.unwrapped.reference).provider, FiniteDifferenceProvider
    )
    result = plan_for(env)
    cost, states = replayed_cost(env, result.U)
    np.testing.assert_allclose(states, result.X, rtol=0, atol=1e-12)
    assert cost == pytest.approx(result.cost, rel=FRICTION_REPLAY_GAP)
    # The frictionless arm's optimum, replayed on the friction plant, is far worse.
    nominal = perturbed_env(None).unwrapped
    frictionless = plan(nominal.task, model=nominal.model)
    assert replayed_cost(env, frictionless.U)[0] > 10 * result.cost


def test_nominal_model_keeps_the_analytic_provider_and_its_plan(model):
    assert isinstance(default_provider(model), AnalyticRK4Provider)
    env = perturbed_env(None)
    unwrapped = env.unwrapped
    explicit = plan_for(env)
    default = plan(unwrapped.task, model=unwrapped.model)
    np.testing.assert_array_equal(explicit.U, default.U)
    assert explicit.cost == default.cost


def test_plan_rejects_a_bad_initial_state():
    with pytest.raises(ValueError, match="initial_state must be 21 finite numbers"):
        plan(initial_state=np.zeros(5))
