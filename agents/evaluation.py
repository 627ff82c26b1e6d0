"""Learned versus optimal: the torque-change cost of any policy with SB3's ``predict``.

:func:`evaluate_policy_cost` rolls a policy (an SB3 model, the :class:`agents.expert.DDPExpert`,
anything with ``predict(obs, state, episode_start, deterministic) -> (actions, state)``)
through the env for given reset seeds and measures per episode

- the cost J of eq. (7) (minus the return; the DDP's optimum is the number to beat),
- its torque-rate term Ts/2 sum_i u_i' W3 u_i (one of
  :data:`~mybot.agents.learning.rollout.COST_TERMS`),
- the total torque change sum_i sum_j |tau_{i+1,j} - tau_{i,j}| = Ts sum_i |u_i|_1 in N m
  (from the applied, clipped torque rates ``info["torque_rate"]``),
- the final end-effector position error |p_N - p*_N| in m (``info["position_error"]``),
- each term of J on its own (from the step's ``info["reward_<term>"]``): where a policy's cost
  lies, beside the optimum's.

Each episode is one :func:`~mybot.agents.learning.rollout.rollout` of the policy.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.learning.rollout import COST_TERMS, Policy, Rollout, rollout

METRICS: tuple[str, ...] = ("cost", "torque_rate_cost", "torque_change", "final_position_error")
"""The per-episode metrics of :class:`EvaluationResult`, in table order."""


@dataclass(frozen=True)
class EvaluationResult:
    """Per-episode metrics of one policy on one env (arrays of shape (E,), E episodes).

    ``cost`` is J (eq. 7, minus the return), ``torque_rate_cost`` its W3 term,
    ``torque_change`` the summed |delta tau| (N m), ``final_position_error`` the last step's
    |p - p*| (m); ``steps`` the episode lengths and ``diverged`` whether the env ended it
    for divergence; ``cost_terms`` holds each term of J (:data:`COST_TERMS`) per episode.
    """

    env_id: str
    env_kwargs: dict[str, Any]
    seeds: np.ndarray
    cost: np.ndarray
    torque_rate_cost: np.ndarray
    torque_change: np.ndarray
    final_position_error: np.ndarray
    steps: np.ndarray
    diverged: np.ndarray
    cost_terms: dict[str, np.ndarray]

    def mean(self, metric: str) -> float:
        return float(np.mean(self._metric(metric)))

    def std(self, metric: str) -> float:
        """Population standard deviation (ddof = 0) over the episodes."""
        return float(np.std(self._metric(metric)))

    def summary(self) -> dict[str, dict[str, float]]:
        """``{metric: {"mean": ..., "std": ...}}`` for every metric of :data:`METRICS`."""
        return {name: {"mean": self.mean(name), "std": self.std(name)} for name in METRICS}

    def to_dict(self) -> dict[str, Any]:
        """JSON-serializable: the settings, the summary and every per-episode value."""
        episodes = {
            name: getattr(self, name).tolist() for name in ("seeds", *METRICS, "steps", "diverged")
        }
        episodes["cost_terms"] = {term: values.tolist() for term, values in self.cost_terms.items()}
        return {
            "env_id": self.env_id,
            "env_kwargs": self.env_kwargs,
            "episodes": len(self.seeds),
            "summary": self.summary(),
            "per_episode": episodes,
        }

    def table(self) -> str:
        """A short text table: one line per metric with its mean and standard deviation."""
        lines = [f"{'metric':<22} {'mean':>14} {'std':>14}"]
        lines += [
            f"{name:<22} {self.mean(name):>14.6g} {self.std(name):>14.6g}" for name in METRICS
        ]
        lines.append(f"{len(self.seeds)} episodes, {int(self.diverged.sum())} diverged")
        return "\n".join(lines)

    def _metric(self, metric: str) -> np.ndarray:
        if metric not in METRICS:
            raise ValueError(f"metric must be one of {METRICS}, got {metric!r}")
        return getattr(self, metric)


def evaluate_policy_cost(
    policy: Policy,
    env_id: str,
    seeds: Sequence[int],
    env_kwargs: dict[str, Any] | None = None,
    normalize_observation: Callable[[np.ndarray], np.ndarray] | None = None,
    deterministic: bool = True,
) -> EvaluationResult:
    """Roll ``policy`` out for one episode per reset seed and measure its cost (eq. 7).

    Parameters
    ----------
    policy : Policy
        Called as ``policy.predict(obs, state, episode_start, deterministic)`` on single
        observations (46,), with ``episode_start = [True]`` on an episode's first step and its
        returned ``state`` passed back (recurrent policies work).
    env_id : str
        A MyBot env id, e.g. ``"mybot_env:MyBotArm-v0"``.
    seeds : sequence of int
        One episode per seed, ``env.reset(seed=seed)``.
    env_kwargs : dict, optional
        Keywords of ``gym.make``.
    normalize_observation : callable, optional
        Applied to each observation before ``predict`` (e.g. a loaded ``VecNormalize``'s
        ``normalize_obs``); the env and the metrics see the raw ones.
    deterministic : bool
        Passed to ``predict``.

    Returns
    -------
    EvaluationResult

    Raises
    ------
    ValueError
        For no seeds, or a policy without ``predict``.
    """
    if not callable(getattr(policy, "predict", None)):
        raise ValueError(
            f"policy must have SB3's predict(observation, state, episode_start, deterministic), "
            f"got {type(policy).__name__}"
        )
    seeds = np.asarray(seeds, dtype=np.int64).reshape(-1)
    if len(seeds) == 0:
        raise ValueError("seeds must name at least one episode")
    env_kwargs = dict(env_kwargs or {})
    env = gym.make(env_id, **env_kwargs)
    timestep = env.unwrapped.task.timestep
    try:
        episodes = [
            rollout(
                env,
                seed,
                policy,
                normalize_observation=normalize_observation,
                deterministic=deterministic,
            )
            for seed in seeds.tolist()
        ]
    finally:
        env.close()
    records = [_metrics(episode, timestep) for episode in episodes]
    episode_terms = [record.pop("cost_terms") for record in records]
    terms = {term: np.array([totals[term] for totals in episode_terms]) for term in COST_TERMS}
    columns = {name: np.array([record[name] for record in records]) for name in records[0]}
    return EvaluationResult(env_id, env_kwargs, seeds, **columns, cost_terms=terms)


def _metrics(episode: Rollout, timestep: float) -> dict[str, Any]:
    """One episode's row of :class:`EvaluationResult`."""
    terms = episode.cost_terms
    return {
        "cost": episode.cost,
        "torque_rate_cost": terms["torque_rate"],
        "torque_change": timestep * episode.torque_rate_l1,
        "final_position_error": episode.final_position_error,
        "steps": episode.steps,
        "diverged": episode.diverged,
        "cost_terms": terms,
    }
