"""Warm starts from DDP demonstrations, applied to a fresh SB3 agent before RL.

``"none"``; ``"bc"``: behaviour cloning of the policy on the demonstrations
(:mod:`mybot.agents.behaviour_cloning`, with DAgger rounds if ``dagger_iterations`` > 0,
labelled by :class:`mybot.agents.expert.DDPExpert` in the demonstrations' expert mode);
``"demos"``: the demonstrations seed the replay buffer (SAC, TD3;
:mod:`mybot.agents.replay_seeding`, which also lowers ``learning_starts`` by the number of seeded
transitions); ``"bc+demos"``: both. Whenever demonstrations are used and observations are
normalized, the VecNormalize observation statistics are first fitted to the demonstration
observations.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecNormalize

from mybot.agents.algorithms import OFF_POLICY_ALGORITHMS, WARM_STARTS
from mybot.agents.behaviour_cloning import (
    BehaviourCloningConfig,
    BehaviourCloningResult,
    behaviour_clone,
    fit_observation_normalization,
)
from mybot.agents.demonstrations import Demonstrations, load_demonstrations
from mybot.agents.replay_seeding import SeedingResult, seed_replay_buffer
from mybot.agents.training.hyperparameters import canonical_env_id


@dataclass(frozen=True)
class WarmStartResult:
    """What :func:`apply_warm_start` did: the cloning's and the seeding's results (or None)."""

    behaviour_cloning: BehaviourCloningResult | None = None
    seeding: SeedingResult | None = None


def check_warm_start(warm_start: str, algo: str, demos: Path | None) -> None:
    """Raise ValueError (saying what to pass instead) unless the combination is usable."""
    if warm_start not in WARM_STARTS:
        raise ValueError(f"warm_start must be one of {WARM_STARTS}, got {warm_start!r}")
    if warm_start == "none" and demos is not None:
        raise ValueError(
            "demonstrations were given but warm_start is 'none': choose --warm-start bc, "
            "demos or bc+demos, or drop --demos"
        )
    if warm_start != "none" and demos is None:
        raise ValueError(
            f"warm start {warm_start!r} needs demonstrations: pass --demos DIR (collect "
            "them with `python -m mybot.experiments.studies.demonstrations`)"
        )
    if seeds_replay_buffer(warm_start) and algo not in OFF_POLICY_ALGORITHMS:
        raise ValueError(
            f"warm start {warm_start!r} seeds a replay buffer, which {algo} has "
            "not: use --warm-start bc with ppo, or --algo sac/td3"
        )


def clones_policy(warm_start: str) -> bool:
    """True for the warm starts that behaviour-clone the policy."""
    return warm_start in ("bc", "bc+demos")


def seeds_replay_buffer(warm_start: str) -> bool:
    """True for the warm starts that seed the replay buffer."""
    return warm_start in ("demos", "bc+demos")


def load_compatible_demonstrations(
    directory: Path, env_id: str, env_kwargs: dict[str, Any]
) -> Demonstrations:
    """Load the demonstrations in ``directory`` and check that they come from ``env_id``.

    Raises
    ------
    ValueError
        If the directory does not exist, or the demonstrations were recorded on another env or
        with observations of another shape. Differing ``env_kwargs`` only warn.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise ValueError(
            f"demonstration directory {directory} does not exist: collect demonstrations with "
            f"`python -m mybot.experiments.studies.demonstrations --env {env_id} --out {directory}`"
        )
    demos = load_demonstrations(directory)
    recorded = str(demos.metadata.get("env_id"))
    if canonical_env_id(recorded) != canonical_env_id(env_id):
        raise ValueError(
            f"the demonstrations in {directory} were collected on {recorded}, but training is "
            f"on {env_id}: collect demonstrations of {env_id}"
        )
    space = gym.make(env_id, **env_kwargs).observation_space
    if demos.observations.shape[1:] != space.shape:
        raise ValueError(
            f"the demonstrations in {directory} have observations of shape "
            f"{demos.observations.shape[1:]}, but {env_id} observes {space.shape}"
        )
    recorded_kwargs = demos.metadata.get("env_kwargs", {})
    if json.loads(json.dumps(env_kwargs)) != recorded_kwargs:
        warnings.warn(
            f"the demonstrations in {directory} were collected with env_kwargs "
            f"{recorded_kwargs}, training uses {env_kwargs}",
            stacklevel=3,
        )
    return demos


def apply_warm_start(
    model: BaseAlgorithm,
    vec_normalize: VecNormalize | None,
    demos: Demonstrations,
    warm_start: str,
    bc_config: BehaviourCloningConfig,
    env_id: str,
    env_kwargs: dict[str, Any],
) -> WarmStartResult:
    """Fit the observation statistics, then clone the policy and/or seed the replay buffer
    of ``model`` as ``warm_start`` asks (see the module docstring)."""
    if vec_normalize is not None:
        fit_observation_normalization(vec_normalize, demos.observations)
    cloning = None
    if clones_policy(warm_start):
        cloning = _clone(model, demos, bc_config, vec_normalize, env_id, env_kwargs)
    seeding = seed_replay_buffer(model, demos) if seeds_replay_buffer(warm_start) else None
    return WarmStartResult(cloning, seeding)


def _clone(
    model: BaseAlgorithm,
    demos: Demonstrations,
    bc_config: BehaviourCloningConfig,
    vec_normalize: VecNormalize | None,
    env_id: str,
    env_kwargs: dict[str, Any],
) -> BehaviourCloningResult:
    if not bc_config.dagger_iterations:
        return behaviour_clone(model, demos, bc_config, vec_normalize)
    from mybot.agents.expert import EXPERT_MODES, DDPExpert

    mode = demos.metadata.get("expert", {}).get("mode", "closed_loop")
    expert = DDPExpert(
        env_id, mode=mode if mode in EXPERT_MODES else "closed_loop", env_kwargs=env_kwargs
    )
    env = gym.make(env_id, **env_kwargs)
    try:
        return behaviour_clone(model, demos, bc_config, vec_normalize, expert=expert, env=env)
    finally:
        env.close()
        expert.close()
