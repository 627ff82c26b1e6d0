"""One rollout loop: a policy or the expert acting on a MyBot env, every step recorded.

:func:`rollout` plays one episode from ``env.reset(seed=seed)``. At each step either the
policy acts (anything with SB3's ``predict``) or the expert does: a :class:`Labeler` labels the
visited state and turns the label, with white noise of std ``noise`` added (DART, Laskey et
al., 2017), into the env action it executes. With both a policy and a labeler, the expert acts
with probability ``beta`` at each step (the DAgger mix of Ross, Gordon and Bagnell, 2011), and
every visited state is labelled whoever acts.

A :class:`Rollout` keeps per step the arm's state, the observation, the action, the reward and
each term of J (eq. 7 and the joint-range and via-point terms, :data:`COST_TERMS`, from the
step's ``info["reward_<term>"]``), the applied torque rate, and the label; and the episode's
final position error. Its totals are summed step by step in episode order, so the cost of an
episode is the same number however it is later used: the evaluation and benchmark of a policy
(:mod:`mybot.agents.evaluation`, :mod:`mybot.agents.benchmark`), demonstrations
(:mod:`mybot.agents.collection`), replays of a plan (:mod:`mybot.agents.optimum`), the DAgger
loop (:mod:`mybot.agents.learning.dagger`) and the DAgger rounds of behaviour cloning
(:mod:`mybot.agents.behaviour_cloning`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from mybot_env.cost import CostTerms

COST_TERMS: tuple[str, ...] = tuple(term.name for term in fields(CostTerms))
"""The terms of J (eq. 7 and the joint-range and via-point terms), which sum to it; the env
reports each step's as ``info["reward_<term>"]``, minus it."""


class Policy(Protocol):
    """Anything with stable-baselines3's ``predict``."""

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]: ...


class Labeler(Protocol):
    """The expert's label at a visited state, and the env action that executes a label: a
    residual torque rate (7,) in Nm/s on the reference-residual env's action
    (:mod:`mybot.agents.learning.labelers`), or an SB3 expert's own action
    (:mod:`mybot.agents.behaviour_cloning`)."""

    def label(self, env: gym.Env, seed: int, step: int, observation: np.ndarray) -> np.ndarray:
        """The label at step ``step`` of reach ``seed``, with ``env`` (reset with ``seed``) in
        the state that ``observation`` observes; called at every step of an episode, in order."""
        ...

    def action(self, env: gym.Env, label: np.ndarray) -> np.ndarray:
        """The action of ``env`` that executes ``label`` (noise added, where there is any)."""
        ...


@dataclass(frozen=True)
class Rollout:
    """One episode: per step (T steps) the arm state x_i (T, 21) before the step, the
    observations (T + 1, d: before each step and after the last), the actions (T, a) stepped,
    the rewards (T,), each term of J per step (:data:`COST_TERMS`, (T,) each, minus its
    reward), the applied torque rates (T, 7), whether the expert acted (T,), and the labels
    (T, 7) where a labeler was given; the final |p - p*| (m) and how the episode ended."""

    seed: int
    states: np.ndarray
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    step_costs: dict[str, np.ndarray]
    torque_rates: np.ndarray
    expert_acted: np.ndarray
    labels: np.ndarray | None
    final_position_error: float
    terminated: bool
    truncated: bool
    diverged: bool

    @property
    def steps(self) -> int:
        return len(self.rewards)

    @property
    def visited(self) -> np.ndarray:
        """The observations (T, d) at which the actions were taken."""
        return self.observations[:-1]

    @property
    def cost(self) -> float:
        """J: minus the rewards, summed step by step."""
        total = 0.0
        for reward in self.rewards:
            total += reward
        return -float(total)

    @property
    def cost_terms(self) -> dict[str, float]:
        """Each term of J over the episode (they sum to :attr:`cost`), summed step by step."""
        totals = {}
        for term, values in self.step_costs.items():
            total = 0.0
            for value in values:
                total += value
            totals[term] = float(total)
        return totals

    @property
    def torque_rate_l1(self) -> float:
        """sum_i |u_i|_1 of the applied torque rates (Nm/s), summed step by step."""
        total = 0.0
        for torque_rate in self.torque_rates:
            total += float(np.abs(torque_rate).sum())
        return total


def rollout(
    env: gym.Env,
    seed: int,
    policy: Policy | None = None,
    labeler: Labeler | None = None,
    beta: float = 0.0,
    noise: float = 0.0,
    rng: np.random.Generator | None = None,
    normalize_observation: Callable[[np.ndarray], np.ndarray] | None = None,
    deterministic: bool = True,
) -> Rollout:
    """Play reach ``seed`` on ``env`` to its end (module docstring).

    Parameters
    ----------
    env : gymnasium.Env
        A MyBot env; the reference-residual one wherever the expert acts.
    seed : int
        ``env.reset(seed=seed)``.
    policy : Policy, optional
        Called as ``policy.predict(obs, state, episode_start, deterministic)`` on single
        observations, with ``episode_start = [True]`` on the first step and its returned
        ``state`` passed back. Without one the expert acts at every step.
    labeler : Labeler, optional
        Labels every visited state; it is the expert that acts.
    beta : float
        With a policy and a labeler: the probability that the expert acts at a step.
    noise : float
        Std of the white noise on the expert's labels (DART), in the labels' unit.
    rng : numpy Generator, optional
        Draws the mix and the noise; needed where either is random.
    normalize_observation : callable, optional
        Applied to each observation before ``predict`` (e.g. a ``VecNormalize``'s
        ``normalize_obs``); the env and the record see the raw ones.
    deterministic : bool
        Passed to ``predict``.

    Raises
    ------
    ValueError
        For neither a policy nor a labeler, a beta outside [0, 1], a negative or non-finite
        noise, or a random mix or noise without ``rng``.
    """
    if policy is None and labeler is None:
        raise ValueError("a rollout needs a policy or a labeler (the expert) to act")
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"beta (the expert's share of the steps) must lie in [0, 1], got {beta}")
    if not (np.isfinite(noise) and noise >= 0.0):
        raise ValueError(f"noise must be a finite std >= 0 (the labels' unit), got {noise}")
    mixed = policy is not None and labeler is not None and 0.0 < beta < 1.0
    if rng is None and (mixed or (noise > 0.0 and labeler is not None)):
        raise ValueError("a random mix (0 < beta < 1) or noise > 0 needs an rng")
    arm = env.unwrapped
    observation, _ = env.reset(seed=seed)
    observations, states, actions, rewards, torque_rates, experts, labels = (
        [observation],
        [],
        [],
        [],
        [],
        [],
        [],
    )
    step_costs: dict[str, list[float]] = {term: [] for term in COST_TERMS}
    state, episode_start, done = None, True, False
    while not done:
        states.append(arm.state)
        label = None if labeler is None else labeler.label(env, seed, len(rewards), observation)
        expert = policy is None or (
            labeler is not None and beta > 0.0 and (beta == 1.0 or rng.random() < beta)
        )
        if expert:
            executed = label + noise * rng.standard_normal(label.shape) if noise > 0 else label
            action = labeler.action(env, executed)
        else:
            policy_input = (
                observation if normalize_observation is None else normalize_observation(observation)
            )
            action, state = policy.predict(
                policy_input,
                state=state,
                episode_start=np.array([episode_start]),
                deterministic=deterministic,
            )
            action = np.asarray(action).reshape(-1)
        observation, reward, terminated, truncated, info = env.step(action)
        observations.append(observation)
        actions.append(np.array(action))
        rewards.append(reward)
        torque_rates.append(np.array(info["torque_rate"]))
        experts.append(expert)
        if label is not None:
            labels.append(label)
        for term in COST_TERMS:
            step_costs[term].append(-info[f"reward_{term}"])
        episode_start, done = False, terminated or truncated
    return Rollout(
        seed=seed,
        states=np.array(states),
        observations=np.array(observations),
        actions=np.array(actions),
        rewards=np.array(rewards),
        step_costs={term: np.array(values) for term, values in step_costs.items()},
        torque_rates=np.array(torque_rates),
        expert_acted=np.array(experts),
        labels=np.array(labels) if labeler is not None else None,
        final_position_error=float(info["position_error"]),
        terminated=bool(terminated),
        truncated=bool(truncated),
        diverged=bool(info["diverged"]),
    )
