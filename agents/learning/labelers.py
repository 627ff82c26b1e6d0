"""The expert's label at a state: what the DDP would apply there, as a residual torque rate.

A learner acts on the reference-residual reach env (:mod:`mybot_env.envs.reference_residual`),
whose action is a residual r on top of the reference's feedforward u*_i. A label is such a
residual in Nm/s, r = u(x) - u*_i, at whatever state x the arm is in. Two experts give one:

- :class:`PlanLabeler`: the closed-loop law of the reach's converged DDP plan,
  u_i(x) = U_i + K_i (x - X_i) (the plan's controls U and states X). The gains K are those of
  the plan's final backward pass with a small joint-space tracking weight added to l_xx
  (:func:`stabilized_gains`): eq. (7) weighs only the hand's pose, so the DDP's own gains leave
  the redundant arm's self-motion unchecked, and a learner that strays from the plan drifts by
  up to radians in joint space while the hand stays within centimetres, into states where the
  linear law is no label at all. On the plan the law is the plan itself, whatever K.
- :class:`MPCLabeler`: the DDP-MPC expert (:class:`~mybot.agents.expert.DDPExpert`,
  ``mode="mpc"``), which re-plans the rest of the reach from the visited state every 10 steps:
  a state far from the plan gets the optimal correction from where the arm is.

Plans of train reaches are cached on disk (:func:`load_or_plan`): one file per block of
:data:`PLAN_BLOCK` seeds, written atomically, so an interrupted run plans nothing twice.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.expert import DDPExpert
from mybot.agents.parallel import Backend, run_units
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID
from mybot.optimizers.backward_pass import backward_pass, expand
from mybot.planning.plan import plan
from mybot.planning.presets import preset_provider
from mybot.planning.problem import MyBotProblem
from mybot_env.envs.arguments import OBSERVATION_DIM
from mybot_env.registration import REACH_ENV_ID

PLAN_BLOCK = 50
"""Train reaches per cached plan file."""

JOINT_TRACKING_WEIGHT = 1e-3
"""Added to l_xx's joint-position block at every step (per rad^2) for :func:`stabilized_gains`;
a tenth of it on the joint velocities."""


@dataclass(frozen=True)
class ExpertPlan:
    """The converged DDP plan of one reach: X (N+1, 21), U (N, 7), K (N, 7, 21)."""

    seed: int
    states: np.ndarray
    controls: np.ndarray
    gains: np.ndarray
    cost: float
    status: str

    def torque_rate(self, step: int, state: np.ndarray) -> np.ndarray:
        """The closed-loop law U_i + K_i (x - X_i) at step i."""
        return self.controls[step] + self.gains[step] @ (state - self.states[step])


def stabilized_gains(
    problem: MyBotProblem, states: np.ndarray, controls: np.ndarray, weight: float
) -> np.ndarray:
    """Feedback gains (N, 7, 21) of the backward pass along a plan, with ``weight`` I added to
    l_xx's joint-position block and ``weight / 10`` I to its joint-velocity block.

    Raises ``RuntimeError`` if the pass finds Q_uu not positive definite (it does not at a
    converged plan, whose Q_uu the weight does not touch).
    """
    n, nq = len(controls), problem.model.nq
    expansion = expand(problem.derivatives(states, controls, False), 2 * nq + problem.model.na,
                       problem.control_dim, n, False)  # fmt: skip
    expansion.lxx[:, :nq, :nq] += weight * np.eye(nq)
    expansion.lxx[:, nq : 2 * nq, nq : 2 * nq] += 0.1 * weight * np.eye(nq)
    backward = backward_pass(expansion, 1e-9, None, None)
    if backward is None:
        raise RuntimeError("the stabilized backward pass found Q_uu not positive definite")
    return backward.K


def plan_task(seed: int) -> ExpertPlan:
    """Plan the reach that the task family's ``reset(seed=seed)`` draws (default preset), with
    the :func:`stabilized_gains` of its plan."""
    env = gym.make(TASK_FAMILY_ENV_ID)
    try:
        env.reset(seed=seed)
        arm = env.unwrapped
        result = plan(task=arm.task, model=arm.model)
        problem = MyBotProblem(
            arm.model, arm.reference, provider=preset_provider(arm.model, "default")
        )
        gains = stabilized_gains(problem, result.X, result.U, JOINT_TRACKING_WEIGHT)
    finally:
        env.close()
    return ExpertPlan(
        seed, result.X, result.U, gains.astype(np.float32), result.cost, result.status.value
    )


def plan_block(seeds: Sequence[int]) -> list[ExpertPlan]:
    """The unit function of :func:`load_or_plan`: the plans of one block of seeds."""
    return [plan_task(seed) for seed in seeds]


def load_or_plan(
    seeds: Sequence[int],
    cache: Path | str,
    backend: Backend | int | None = 1,
    progress: bool = True,
) -> list[ExpertPlan]:
    """The plans of ``seeds`` in their order, from ``cache`` where a block is stored, else
    planned (one unit per block of :data:`PLAN_BLOCK` seeds on ``backend``) and stored.

    Each block file names the env its reaches were drawn from; a block of another env (or one
    written before blocks named it, when the family was ``MyBotArmReach-v0``) is refused with
    a ``ValueError``, never used for the task family's reaches.
    """
    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    blocks = [list(seeds[k : k + PLAN_BLOCK]) for k in range(0, len(seeds), PLAN_BLOCK)]
    paths = [cache / f"plans-{block[0]:06d}-{len(block)}.npz" for block in blocks]
    plans = {k: _read_block(path, cache) for k, path in enumerate(paths) if path.is_file()}

    def store(index: int, block: list[ExpertPlan]) -> None:
        _write_block(paths[index], block)
        plans[index] = block

    run_units(
        plan_block, blocks, store, backend, set(plans), progress, f"plans ({PLAN_BLOCK} a unit)"
    )
    return [entry for k in range(len(blocks)) for entry in plans[k]]


def _read_block(path: Path, cache: Path) -> list[ExpertPlan]:
    with np.load(path) as stored:
        env_id = str(stored["env_id"]) if "env_id" in stored else REACH_ENV_ID
        if env_id != TASK_FAMILY_ENV_ID:
            raise ValueError(
                f"{path} holds plans of {env_id}'s reaches, not of the task family "
                f"{TASK_FAMILY_ENV_ID}'s: give another plan cache or delete {cache}"
            )
        columns = ("seed", "X", "U", "K", "cost", "status")
        return [
            ExpertPlan(int(s), x, u, k, float(c), str(st))
            for s, x, u, k, c, st in zip(*(stored[name] for name in columns), strict=True)
        ]


def _write_block(path: Path, block: list[ExpertPlan]) -> None:
    temporary = path.with_name(path.stem + ".tmp.npz")
    np.savez(
        temporary,
        env_id=TASK_FAMILY_ENV_ID,
        seed=[p.seed for p in block],
        X=[p.states for p in block],
        U=[p.controls for p in block],
        K=[p.gains for p in block],
        cost=[p.cost for p in block],
        status=[p.status for p in block],
    )
    os.replace(temporary, path)


def residual_wrapper(env: gym.Env) -> Any:
    """The :class:`~mybot_env.envs.reference_residual.ReferenceResidual` wrapper inside ``env``.

    Raises ``ValueError`` if ``env`` is not a reference-residual env."""
    wrapper = env
    while not hasattr(wrapper, "reference_torque_rate"):
        if not hasattr(wrapper, "env"):
            raise ValueError(
                "the expert acts and labels on the reference-residual env: make it with "
                "gym.make(..., reference_residual=True)"
            )
        wrapper = wrapper.env
    return wrapper


class ResidualLabeler:
    """A labeler of residual torque rates (Nm/s): what both labelers execute, and release."""

    def action(self, env: gym.Env, label: np.ndarray) -> np.ndarray:
        """The reference-residual env's action r / residual_scale that applies residual r."""
        return label / residual_wrapper(env).residual_scale

    def close(self) -> None:
        """Nothing to release."""


class PlanLabeler(ResidualLabeler):
    """Labels by the closed-loop law of each reach's plan (module docstring)."""

    def __init__(self, plans: Mapping[int, ExpertPlan]) -> None:
        self.plans = plans

    def label(self, env: gym.Env, seed: int, step: int, observation: np.ndarray) -> np.ndarray:
        """u_i(x) - u*_i at the env's state x.

        Raises ``KeyError`` naming the seed if it has no plan."""
        if seed not in self.plans:
            raise KeyError(f"no plan of reach {seed}: plan it before labelling it")
        law = self.plans[seed].torque_rate(step, env.unwrapped.state)
        return law - residual_wrapper(env).reference_torque_rate()


class MPCLabeler(ResidualLabeler):
    """Labels by the DDP-MPC expert re-planned at the visited state (module docstring)."""

    def __init__(self) -> None:
        self.expert = DDPExpert(TASK_FAMILY_ENV_ID, mode="mpc")

    def label(self, env: gym.Env, seed: int, step: int, observation: np.ndarray) -> np.ndarray:
        """u_MPC(x_i) - u*_i, with the MPC's episode restarted at step 0."""
        action, _ = self.expert.predict(
            observation[:OBSERVATION_DIM], episode_start=np.array([step == 0])
        )
        return action * self.expert.action_scale - residual_wrapper(env).reference_torque_rate()

    def close(self) -> None:
        """Release the expert's derivative threads."""
        self.expert.close()
