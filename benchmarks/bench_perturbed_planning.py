"""Plan the paper task on perturbed plants and replay each plan through the perturbed env.

For each plant (``gym.make("mybot_env:MyBotArm-v0", plant=...)``, reset with seed 0) the script
plans with :func:`mybot.planning.plan.plan` on ``env.unwrapped.plant_model``, the env's nominal
reference and its start state, replays the controls through ``env.step`` and prints the
provider that ``plan`` chose, the planned J, the replayed J (minus the return), their gap and
the solve's wall time, beside the nominal arm's plan. On the friction plant it also prints the
alternatives to MuJoCo's finite differences: analytic derivatives of a smooth stand-in for the
friction (none, or viscous damping f / v_s) with MuJoCo's rollouts, and a plan made wholly on
the stand-in and replayed on the true plant.

Usage: ``python benchmarks/bench_perturbed_planning.py [--frictionloss 0.5] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import copy
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np

import mybot_env  # noqa: F401  (registers the ids)
from mybot.optimizers.ddp import DDPResult, solve
from mybot.planning.analytic_derivatives import AnalyticRK4Provider
from mybot.planning.plan import coarse_warm_start, plan
from mybot.planning.presets import default_provider, preset_options
from mybot.planning.problem import MyBotProblem
from mybot_env.envs.perturbed_plant import PlantPerturbation


def replayed_cost(env: gym.Env, controls: np.ndarray) -> float:
    """Minus the return of ``controls`` through ``env.step`` after ``reset(seed=0)``."""
    env.reset(seed=0)
    unwrapped = env.unwrapped
    return -sum(env.step(unwrapped.action_from_torque_rate(u))[1] for u in controls)


def best_time(solve_once: Callable[[], DDPResult], repeats: int) -> tuple[DDPResult, float]:
    """The result of ``solve_once`` and its best wall time over ``repeats`` runs."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = solve_once()
        times.append(time.perf_counter() - start)
    return result, min(times)


def plan_on(env: gym.Env) -> DDPResult:
    """:func:`plan` on the env's plant, toward its nominal reference, from its start state."""
    unwrapped = env.unwrapped
    return plan(
        unwrapped.task,
        model=unwrapped.plant_model,
        reference=unwrapped.reference,
        initial_state=unwrapped.state,
    )


def row(name: str, env: gym.Env, result: DDPResult, seconds: float, provider: str) -> None:
    replayed = replayed_cost(env, result.U)
    print(
        f"{name:<44} {provider:<26} {result.cost:11.6f} {replayed:11.6f} "
        f"{replayed - result.cost:10.1e} {seconds:8.2f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frictionloss", type=float, default=0.5, help="Nm, every joint")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    friction = args.frictionloss
    plants = {
        "nominal": None,
        "mass/inertia 0.2, CoM 1 cm": PlantPerturbation(
            mass_scale=0.2, inertia_scale=0.2, com_offset=0.01
        ),
        "damping 0.3 Nm s/rad": PlantPerturbation(damping=0.3),
        f"frictionloss {friction} Nm": PlantPerturbation(frictionloss=friction),
    }
    print(
        f"{'plant / planner':<44} {'derivatives':<26} {'planned J':>11} {'replayed J':>11} "
        f"{'gap':>10} {'time (s)':>8}"
    )
    for name, plant in plants.items():
        env = gym.make("mybot_env:MyBotArm-v0", plant=plant)
        env.reset(seed=0)
        result, seconds = best_time(lambda env=env: plan_on(env), args.repeats)
        provider = default_provider(env.unwrapped.plant_model)
        row(name, env, result, seconds, type(provider).__name__)

    # Smooth stand-ins for the friction: frictionless, or viscous damping f / v_s.
    env = gym.make("mybot_env:MyBotArm-v0", plant=PlantPerturbation(frictionloss=friction))
    env.reset(seed=0)
    unwrapped = env.unwrapped
    model, reference, start = unwrapped.plant_model, unwrapped.reference, unwrapped.state
    settings = preset_options("default")
    for velocity in (None, 1.0):
        smooth = copy.copy(model)
        smooth.dof_frictionloss[:] = 0.0
        label = "no friction" if velocity is None else f"damping f/{velocity} rad/s"
        if velocity is not None:
            smooth.dof_damping[:] += friction / velocity
        problem = MyBotProblem(
            model, reference, provider=AnalyticRK4Provider(smooth), initial_state=start
        )

        def hybrid(problem: MyBotProblem = problem) -> DDPResult:
            warm = coarse_warm_start(problem, settings)
            return solve(problem, problem.initial_state, warm.controls, settings)

        result, seconds = best_time(hybrid, args.repeats)
        row("  MuJoCo rollouts, derivatives of stand-in", env, result, seconds, label)
        result, seconds = best_time(
            lambda smooth=smooth: plan(
                unwrapped.task, model=smooth, reference=reference, initial_state=start
            ),
            args.repeats,
        )
        row("  planned on the stand-in, replayed on plant", env, result, seconds, label)


if __name__ == "__main__":
    main()
