"""RL fine-tuning that keeps a learned reach policy and improves it: residual random search.

The prior is a :class:`~mybot.agents.residual_policy.ResidualReachPolicy` (``mybot distill``)
on the reference-residual env. Fine-tuning keeps it frozen and learns a small correction on top,
zero at the start (so step 0 *is* the prior), in action units (a = r / residual_scale):

    a_theta(o)_j = a_prior(o)_j + sum_b gamma_jb (K_jb e_b)_j / s + beta_j m_j(o) + 0.1 c_j,

with e_b the q, qdot and tau blocks of the observed reference error x - x*, K_jb the prior's
feedback gain on them, m(o) its MLP term in action units and s the residual scale: theta holds
the 35 numbers gamma (7 x 3, relative changes of each joint's position, velocity and torque
feedback), beta (7, relative changes of the MLP term) and c (7, offsets). These few, well
scaled directions are where a cloned policy's closed-loop cost is most sensitive (too weak or
too strong feedback, an MLP that extrapolates badly off the demonstrations), and the
correction folds exactly into the prior's own parameters (K and the MLP's last layer,
:meth:`PriorCorrection.fold`), so the fine-tuned policy is again a ``ResidualReachPolicy`` in
the same directory format.

theta is trained by Augmented Random Search (ARS V2-t, Mania et al. 2018), a return-based
method that needs no critic: the env is deterministic and each training task's DDP optimum
J* is known from its plan, so the objective of a batch of train tasks is exact,

    L(theta) = mean_tasks [ J_theta / J* + lambda * mean_steps |a_theta(o) - a_prior(o)|^2 ],

the benchmark's ratio plus the pull to the prior (TD3+BC's |pi(s) - pi_prior(s)|^2 on the
visited states; it falls monotonically as theta moves toward 0, the prior). Each iteration
draws tasks and directions delta, rolls theta +- sigma delta through every task (all episodes
in lock-step, one batched network call a step) and steps theta along the best directions.

:func:`fine_tune` checkpoints after every iteration (``checkpoint.json``), scores the policy on
validation tasks periodically and keeps the best so far in ``policy.pt``/``policy.json``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from tqdm.auto import tqdm

from mybot.agents.residual_policy import (
    PolicyRecord,
    ResidualNetwork,
    ResidualReachPolicy,
    load_residual_policy,
    weights_digest,
)
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID
from mybot_env.envs.reference_residual import STATE_ERROR
from mybot_env.model import CONTROL_DIM

STATE_BLOCKS = (slice(0, 7), slice(7, 14), slice(14, 21))
"""The q, qdot and tau entries of x - x* (of the observation's STATE_ERROR slice)."""
PARAMETER_DIM = CONTROL_DIM * (len(STATE_BLOCKS) + 2)
OFFSET_UNIT = 0.1
"""Action units (of residual_scale Nm/s) of a unit c entry."""
CHECKPOINT_FILE = "checkpoint.json"
LAST_DIR = "last"
EPISODE_STEPS = 200
"""Steps of a reach episode (N of the reach family)."""


@dataclass(frozen=True)
class FineTuningConfig:
    """Settings of :func:`fine_tune`; ``timesteps`` counts training env steps only."""

    timesteps: int = 100_000
    directions: int = 4
    top_directions: int = 4
    tasks_per_iteration: int = 6
    noise: float = 0.03
    step_size: float = 0.04
    prior_pull: float = 1.0
    validation_tasks: int = 20
    validation_every: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        positive = ("timesteps", "directions", "tasks_per_iteration", "validation_tasks")
        for name in positive + ("validation_every",):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if not 1 <= self.top_directions <= self.directions:
            raise ValueError(
                f"top_directions must lie between 1 and directions ({self.directions}), got "
                f"{self.top_directions}"
            )
        for name in ("noise", "step_size"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if not (np.isfinite(self.prior_pull) and self.prior_pull >= 0):
            raise ValueError(f"prior_pull must be a number >= 0, got {self.prior_pull!r}")

    @property
    def steps_per_iteration(self) -> int:
        """Env steps of one iteration (200-step reaches, both signs of every direction)."""
        return 2 * self.directions * self.tasks_per_iteration * EPISODE_STEPS


class PriorCorrection:
    """The frozen prior plus the correction of theta (module docstring), batched over rows."""

    def __init__(self, prior: ResidualReachPolicy) -> None:
        if prior.record.members != 1:
            raise ValueError(
                f"the prior is an ensemble of {prior.record.members} policies; fine-tune a single "
                "distilled policy (one of its members) instead"
            )
        self.prior = prior
        self.scale = prior.residual_scale

    @staticmethod
    def split(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(gamma (.., 7, 3), beta (.., 7), c (.., 7)) of parameter rows (.., 35)."""
        theta = np.asarray(theta, dtype=float)
        if theta.shape[-1] != PARAMETER_DIM:
            raise ValueError(f"theta must have {PARAMETER_DIM} entries, got {theta.shape}")
        gain_size = CONTROL_DIM * len(STATE_BLOCKS)
        gamma = theta[..., :gain_size].reshape(*theta.shape[:-1], CONTROL_DIM, len(STATE_BLOCKS))
        return gamma, theta[..., gain_size:-CONTROL_DIM], theta[..., -CONTROL_DIM:]

    def actions(self, observations: np.ndarray, thetas: np.ndarray) -> tuple[np.ndarray, ...]:
        """Unclipped actions of row k's theta on observation k, and the correction part.

        ``observations`` (n, the prior's observation size), ``thetas`` (n, 35); returns
        (a_theta, a_theta - a_prior).
        """
        network = self.prior.network
        with th.no_grad():
            obs = th.as_tensor(observations, dtype=th.float64)
            mlp = (network.normalized_mlp(obs.float()) * network.label_std).double().numpy()
        error = observations[:, STATE_ERROR]
        gain = network.feedback.numpy()
        blocks = np.stack([error[:, b] @ gain[:, b].T for b in STATE_BLOCKS], axis=-1)
        prior = (blocks.sum(-1) + mlp) / self.scale
        gamma, beta, offset = self.split(thetas)
        correction = np.sum(gamma * blocks, axis=-1) / self.scale
        correction += beta * mlp / self.scale + OFFSET_UNIT * offset
        return prior + correction, correction

    def fold(self, theta: np.ndarray) -> ResidualNetwork:
        """A copy of the prior's network whose output is a_theta's (times residual_scale)."""
        gamma, beta, offset = self.split(theta)
        network = ResidualNetwork(
            tuple(self.prior.record.hidden), self.prior.network.observation_dim
        )
        network.load_state_dict(self.prior.network.state_dict())
        last = network.mlp[-1]
        with th.no_grad():
            for k, block in enumerate(STATE_BLOCKS):
                factor = th.as_tensor(1.0 + gamma[:, k], dtype=th.float64)
                network.feedback[:, block] *= factor[:, None]
            factor = th.as_tensor(1.0 + beta, dtype=th.float32)
            last.weight.mul_(factor[:, None])
            shift = th.as_tensor(self.scale * OFFSET_UNIT * offset, dtype=th.float32)
            last.bias.copy_(last.bias * factor + shift / network.label_std)
        return network.eval()

    def policy(self, theta: np.ndarray, training: dict[str, Any]) -> ResidualReachPolicy:
        """The folded policy, its record's ``training`` replaced by ``training``."""
        record = PolicyRecord(**{**asdict(self.prior.record), "training": training})
        return ResidualReachPolicy(self.fold(theta), record)


class LockstepRollouts:
    """Episodes of many (task, theta) pairs stepped together on the reference-residual env."""

    def __init__(self, correction: PriorCorrection) -> None:
        self.correction = correction
        self.kwargs = dict(correction.prior.record.env_kwargs)
        self.envs: list[gym.Env] = []

    def run(self, seeds: Sequence[int], thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """(J per episode, mean squared correction per episode, env steps taken)."""
        while len(self.envs) < len(seeds):
            self.envs.append(gym.make(TASK_FAMILY_ENV_ID, **self.kwargs))
        envs = self.envs[: len(seeds)]
        observations = np.array(
            [env.reset(seed=int(s))[0] for env, s in zip(envs, seeds, strict=True)]
        )
        cost = np.zeros(len(seeds))
        pull = np.zeros(len(seeds))
        steps = np.zeros(len(seeds))
        alive = np.ones(len(seeds), dtype=bool)
        while alive.any():
            index = np.flatnonzero(alive)
            actions, correction = self.correction.actions(observations[index], thetas[index])
            for k, action in zip(index, np.clip(actions, -1.0, 1.0), strict=True):
                observation, reward, terminated, truncated, _ = envs[k].step(action)
                observations[k] = observation
                cost[k] -= reward
                alive[k] = not (terminated or truncated)
            pull[index] += np.sum(correction**2, axis=1)
            steps[index] += 1
        return cost, pull / steps, int(steps.sum())

    def close(self) -> None:
        for env in self.envs:
            env.close()


def fine_tuning_loss(ratios: np.ndarray, pulls: np.ndarray, prior_pull: float) -> np.ndarray:
    """L per episode: J/J* plus ``prior_pull`` times the mean |a_theta - a_prior|^2."""
    return np.asarray(ratios) + prior_pull * np.asarray(pulls)


def ars_update(
    theta: np.ndarray,
    deltas: np.ndarray,
    loss_plus: np.ndarray,
    loss_minus: np.ndarray,
    top_directions: int,
    step_size: float,
) -> np.ndarray:
    """One ARS V2-t step on a loss to minimize: theta - alpha/(b sd) sum_top (L+ - L-) delta.

    ``deltas`` (P, d) are the directions, ``loss_plus``/``loss_minus`` (P,) the batch losses at
    theta +- noise * delta; the b directions with the lowest min(L+, L-) are used and sd is the
    spread of their 2b losses (a step is then invariant to the loss's scale).
    """
    best = np.argsort(np.minimum(loss_plus, loss_minus))[:top_directions]
    spread = np.std(np.concatenate([loss_plus[best], loss_minus[best]]))
    if spread <= 1e-12:
        return theta.copy()
    difference = (loss_plus[best] - loss_minus[best])[:, None]
    return theta - step_size / (top_directions * spread) * np.sum(difference * deltas[best], 0)


def _write_json(path: Path, content: dict[str, Any]) -> None:
    partial = path.with_suffix(".partial")
    partial.write_text(json.dumps(content, indent=1) + "\n")
    os.replace(partial, path)


def _resume_state(
    out: Path, config: FineTuningConfig, digest: str, train_seeds: Sequence[int]
) -> dict[str, Any] | None:
    """The checkpoint in ``out`` if it belongs to the same run; ValueError if it does not."""
    path = out / CHECKPOINT_FILE
    if not path.is_file():
        return None
    state = json.loads(path.read_text())
    stored = {k: v for k, v in state["config"].items() if k != "timesteps"}
    wanted = {k: v for k, v in asdict(config).items() if k != "timesteps"}
    reasons = [
        f"{k}: {stored.get(k)!r} there, {v!r} now" for k, v in wanted.items() if stored.get(k) != v
    ]
    if state["prior_sha256"] != digest:
        reasons.append("the prior's weights differ")
    if state["train_seeds"] != list(train_seeds):
        reasons.append("the training tasks differ")
    if reasons:
        raise ValueError(
            f"{out} holds a fine-tuning run with other settings ({'; '.join(reasons)}); pass "
            "the same settings to resume it, or another --out to start afresh"
        )
    return state


def fine_tune(
    prior_dir: Path | str,
    out: Path | str,
    config: FineTuningConfig,
    train_seeds: Sequence[int],
    train_optimum: Sequence[float],
    validation_seeds: Sequence[int],
    validation_optimum: Sequence[float],
    progress: bool = True,
) -> dict[str, Any]:
    """Fine-tune the prior in ``prior_dir`` (module docstring); write the best policy to ``out``.

    ``train_seeds`` are the reset seeds the iterations draw their tasks from and
    ``train_optimum`` their DDP costs J*; ``validation_seeds``/``validation_optimum`` the tasks
    that select the kept policy (their first ``config.validation_tasks``). A rerun with the same
    ``out`` and settings resumes from ``checkpoint.json`` (up to a new ``timesteps``).
    Returns the checkpoint's content: ``history`` holds (env steps, validation mean ratio, ...)
    of every scoring.

    Raises
    ------
    ValueError
        For a prior that is not a residual reach policy, mismatched seed and optimum lists, a
        non-positive J*, or an ``out`` holding a run with other settings.
    """
    prior_dir, out = Path(prior_dir), Path(out)
    prior = load_residual_policy(prior_dir)
    train_optimum = np.asarray(train_optimum, dtype=float)
    validation_optimum = np.asarray(validation_optimum, dtype=float)[: config.validation_tasks]
    validation_seeds = list(validation_seeds)[: config.validation_tasks]
    if len(train_seeds) != len(train_optimum) or len(validation_seeds) != len(validation_optimum):
        raise ValueError("each training and validation seed needs its optimum J* (same lengths)")
    if len(train_seeds) < config.tasks_per_iteration or len(validation_seeds) < 1:
        raise ValueError(
            f"need at least tasks_per_iteration ({config.tasks_per_iteration}) training tasks "
            "and one validation task"
        )
    if np.any(train_optimum <= 0) or np.any(validation_optimum <= 0):
        raise ValueError("every optimum J* must be positive")
    out.mkdir(parents=True, exist_ok=True)
    digest = weights_digest(prior_dir)  # a resumed run must start from the same prior
    state = _resume_state(out, config, digest, [int(s) for s in train_seeds])
    correction = PriorCorrection(prior)
    rollouts = LockstepRollouts(correction)
    zero = np.zeros(PARAMETER_DIM)
    if state is None:
        state = {
            "config": asdict(config), "prior": str(prior_dir), "prior_sha256": digest,
            "train_seeds": [int(s) for s in train_seeds], "iteration": 0, "env_steps": 0,
            "validation_env_steps": 0, "theta": zero.tolist(), "best_theta": zero.tolist(),
            "best_ratio": None, "history": [],
            "rng": np.random.default_rng(config.seed).bit_generator.state,
        }  # fmt: skip
    state["config"]["timesteps"] = config.timesteps
    rng = np.random.default_rng()
    rng.bit_generator.state = state["rng"]
    theta = np.array(state["theta"])

    def validate() -> None:
        seeds = validation_seeds
        cost, _, steps = rollouts.run(seeds, np.tile(theta, (len(seeds), 1)))
        ratios = cost / validation_optimum
        state["validation_env_steps"] += steps
        entry = {
            "iteration": state["iteration"], "env_steps": state["env_steps"],
            "mean_ratio": float(ratios.mean()), "median_ratio": float(np.median(ratios)),
            "max_ratio": float(ratios.max()),
        }  # fmt: skip
        state["history"].append(entry)
        if state["best_ratio"] is None or entry["mean_ratio"] < state["best_ratio"]:
            state["best_ratio"], state["best_theta"] = entry["mean_ratio"], theta.tolist()
            correction.policy(theta, _training_record(state)).save(out)

    try:
        if not state["history"]:
            validate()
            _write_json(out / CHECKPOINT_FILE, {**state, "rng": rng.bit_generator.state})
        bar = tqdm(
            total=config.timesteps, initial=min(state["env_steps"], config.timesteps),
            desc="fine-tuning", unit="step", disable=not progress,
        )  # fmt: skip
        while state["env_steps"] + config.steps_per_iteration <= config.timesteps:
            picks = rng.choice(len(train_seeds), config.tasks_per_iteration, replace=False)
            deltas = rng.standard_normal((config.directions, PARAMETER_DIM))
            signed = np.concatenate([deltas, -deltas]) * config.noise + theta
            rows = np.repeat(signed, len(picks), axis=0)
            seeds = np.tile(np.asarray(train_seeds)[picks], len(signed))
            cost, pull, steps = rollouts.run(seeds.tolist(), rows)
            ratios = cost / np.tile(train_optimum[picks], len(signed))
            loss = fine_tuning_loss(ratios, pull, config.prior_pull)
            loss = loss.reshape(len(signed), len(picks)).mean(1)
            plus, minus = loss[: config.directions], loss[config.directions :]
            theta = ars_update(theta, deltas, plus, minus, config.top_directions, config.step_size)
            state["iteration"] += 1
            state["env_steps"] += steps
            state["theta"] = theta.tolist()
            bar.update(steps)
            bar.set_postfix(train_loss=f"{loss.mean():.3f}", best_val=f"{state['best_ratio']:.3f}")
            if state["iteration"] % config.validation_every == 0:
                validate()
            _write_json(out / CHECKPOINT_FILE, {**state, "rng": rng.bit_generator.state})
        bar.close()
        if state["history"][-1]["iteration"] != state["iteration"]:
            validate()
            _write_json(out / CHECKPOINT_FILE, {**state, "rng": rng.bit_generator.state})
        correction.policy(theta, _training_record(state)).save(out / LAST_DIR)
    finally:
        rollouts.close()
    return state


def _training_record(state: dict[str, Any]) -> dict[str, Any]:
    """``policy.json``'s training entry of a fine-tuned policy."""
    return {
        "method": "residual ARS fine-tuning",
        "prior": state["prior"],
        "prior_sha256": state["prior_sha256"],
        "config": state["config"],
        "iteration": state["iteration"],
        "env_steps": state["env_steps"],
        "validation_mean_ratio": state["history"][-1]["mean_ratio"] if state["history"] else None,
    }
