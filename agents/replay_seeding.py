"""Seeding an off-policy agent's (SAC, TD3) replay buffer with DDP demonstration transitions.

Each demonstration transition is stored exactly as SB3's own ``collect_rollouts`` would have
stored it had the agent taken that action itself:

- observations, next observations and rewards *raw*, as the env returned them: SB3 stores the
  original (unnormalized) values and normalizes them with the current :class:`VecNormalize`
  statistics only when it samples a batch;
- the action *scaled*, ``policy.scale_action(clip(a, low, high))``: the buffer holds actions in
  [-1, 1] (for the MyBot envs' Box(-1, 1) the identity), clipped first as ``env.step`` clips;
- ``done = terminated or truncated`` with ``infos = [{"TimeLimit.truncated": truncated and not
  terminated}]``, as a VecEnv reports them; ``next_observations`` is the episode's true final
  observation (what SB3 takes from ``infos["terminal_observation"]``).

How SB3 2.9's :class:`ReplayBuffer` then treats the episode end at N (a truncation: the env
truncates after its horizon): with ``handle_timeout_termination=True`` (SB3's default) it
records ``dones=1`` and ``timeouts=1`` and samples ``done * (1 - timeout) = 0``, so the critic
bootstraps from x_N like for any time limit; with ``handle_timeout_termination=False`` the
sampled done is 1 and x_N is treated as terminal. Only a diverged episode (``terminated``) is
always terminal. Seeded and self-collected transitions follow the same rule, whichever the
buffer uses.

``learning_starts``: SB3 counts it in the agent's *own* steps (``num_timesteps``): before it the
agent acts uniformly at random and takes no gradient step. A buffer seeded with M transitions
already holds data, so :func:`seed_replay_buffer` lowers it to ``max(0, learning_starts - M)``:
gradient steps begin once the buffer holds ``learning_starts`` transitions in all, as they
would without seeding, and the random warm-up is shortened by M steps (skipped when
M >= learning_starts, so a behaviour-cloned actor acts from the first step).

With n_envs > 1 the buffer holds one column per env and SB3 samples any column below its
write position, so transitions are added n_envs at a time; the last ``M mod n_envs`` are left
out (with a warning) rather than leaving an invalid entry.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from mybot.agents.demonstrations import Demonstrations


@dataclass(frozen=True)
class SeedingResult:
    """What :func:`seed_replay_buffer` stored.

    Attributes
    ----------
    transitions : int
        Demonstration transitions added to the buffer.
    learning_starts : int
        The agent's ``learning_starts`` after seeding.
    previous_learning_starts : int
        Its value before.
    """

    transitions: int
    learning_starts: int
    previous_learning_starts: int


def seed_replay_buffer(
    model: OffPolicyAlgorithm,
    demonstrations: Demonstrations,
    adjust_learning_starts: bool = True,
) -> SeedingResult:
    """Add the demonstrations' transitions to ``model.replay_buffer`` (see the module docstring).

    Parameters
    ----------
    model : SAC or TD3 (any OffPolicyAlgorithm with a plain ReplayBuffer)
        The agent, already built (its buffer exists).
    demonstrations : Demonstrations
        Transitions of the agent's env (raw observations, env actions).
    adjust_learning_starts : bool
        Lower ``model.learning_starts`` by the number of seeded transitions (floor 0).

    Returns
    -------
    SeedingResult

    Raises
    ------
    ValueError
        For an on-policy model (no replay buffer), a dict or HER buffer, demonstrations whose
        observation or action shape differs from the agent's spaces, or more transitions than
        the buffer holds (they would overwrite each other: raise ``buffer_size``).
    """
    if not isinstance(model, OffPolicyAlgorithm):
        raise ValueError(
            f"replay seeding needs an off-policy agent (SAC or TD3); {type(model).__name__} has "
            "no replay buffer. Use --warm-start bc for on-policy algorithms"
        )
    buffer = model.replay_buffer
    if not isinstance(buffer, ReplayBuffer) or isinstance(buffer, DictReplayBuffer):
        raise ValueError(f"replay seeding supports SB3's ReplayBuffer, got {type(buffer).__name__}")
    observations = _checked(demonstrations.observations, buffer.obs_shape, "observations")
    next_observations = _checked(
        demonstrations.next_observations, buffer.obs_shape, "next_observations"
    )
    actions = _checked(demonstrations.actions, (buffer.action_dim,), "actions")
    space = model.action_space
    scaled_actions = model.policy.scale_action(np.clip(actions, space.low, space.high))
    dones = demonstrations.terminated | demonstrations.truncated
    timeouts = demonstrations.truncated & ~demonstrations.terminated

    n_envs = buffer.n_envs
    count = len(observations) - len(observations) % n_envs
    capacity = buffer.buffer_size * n_envs
    if count > capacity:
        raise ValueError(
            f"the replay buffer holds {capacity} transitions but the demonstrations have "
            f"{count}: raise buffer_size above {count} (plus room for the agent's own steps)"
        )
    if count < len(observations):
        warnings.warn(
            f"{len(observations) - count} of {len(observations)} demonstration transitions left "
            f"out: the buffer is filled {n_envs} transitions (one per env) at a time",
            stacklevel=2,
        )
    for start in range(0, count, n_envs):
        rows = slice(start, start + n_envs)
        buffer.add(
            observations[rows],
            next_observations[rows],
            scaled_actions[rows],
            demonstrations.rewards[rows],
            dones[rows],
            [{"TimeLimit.truncated": bool(timeout)} for timeout in timeouts[rows]],
        )
    previous = model.learning_starts
    if adjust_learning_starts:
        model.learning_starts = max(0, previous - count)
    return SeedingResult(count, model.learning_starts, previous)


def _checked(array: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    array = np.asarray(array)
    if array.shape[1:] != tuple(shape):
        raise ValueError(
            f"demonstration {name} have shape {array.shape}, but the agent's buffer expects "
            f"(M, {', '.join(map(str, shape))}): were they collected on another env?"
        )
    return array
