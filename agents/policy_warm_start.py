"""A learned policy's rollout on a reach as the DDP solver's first guess.

A policy trained to imitate the optimum (e.g. ``experiments/policies/reach-best``) plays a
reach in one pass of ``env.step`` and ends near that reach's optimum, so its applied torque
rates u_i are a first iterate for :func:`mybot.planning.plan.plan` (``initial_controls``), in
place of the coarse-grid optimum or eq. (9)'s controls. The rollout is the one loop of
:func:`mybot.agents.learning.rollout.rollout`, and the torque rates are those its env applied
and scored (``info["torque_rate"]``, after the action's clipping), so the solver's first cost
is the rollout's J (eq. 7) where the plan is made on the env's own task, model and reference::

    env = gym.make("MyBotArmReach-v1", **RunPolicy(run).env_kwargs())
    controls = policy_warm_start(env, seed, policy)
    arm = env.unwrapped
    result = plan(arm.task, model=arm.model, reference=arm.reference, initial_controls=controls)
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np

from mybot.agents.learning.rollout import Policy, rollout


def policy_warm_start(
    env: gym.Env,
    seed: int,
    policy: Policy,
    normalize_observation: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """The torque rates (N, 7), Nm/s, that ``policy`` applies on reach ``seed`` of ``env``
    (the env it acts on, e.g. the reference-residual one), played deterministically; ``env``
    is left at the rollout's end, its task, model and reference those of the reach.

    Raises
    ------
    ValueError
        If the rollout diverged or ended before the task's N steps: it is no first guess for
        the whole horizon (plan from the default warm start instead).
    """
    played = rollout(env, seed, policy, normalize_observation=normalize_observation)
    horizon = env.unwrapped.task.horizon
    if played.diverged or played.steps != horizon:
        raise ValueError(
            f"the policy's rollout on reach {seed} "
            f"{'diverged' if played.diverged else 'ended'} after {played.steps} of {horizon} "
            "steps, so it gives no initial controls; plan this reach from plan's default start"
        )
    return played.torque_rates
