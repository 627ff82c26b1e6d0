"""The SB3 callbacks of a training: progress bar, periodic checkpoints, evaluations and the
critic warm-up."""

from __future__ import annotations

from pathlib import Path

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from torch.utils.hooks import RemovableHandle
from tqdm import tqdm

from mybot.agents.training.artifacts import save_checkpoint


class TqdmProgress(BaseCallback):
    """A tqdm bar of agent steps toward the target (SB3's own bar needs ``rich``)."""

    def __init__(self, total_timesteps: int) -> None:
        super().__init__()
        self.total_timesteps = total_timesteps
        self.bar: tqdm | None = None

    def _on_training_start(self) -> None:
        self.bar = tqdm(total=self.total_timesteps, initial=self.num_timesteps, unit="step")

    def _on_step(self) -> bool:
        assert self.bar is not None
        self.bar.update(self.num_timesteps - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        """Close the bar (also after an interruption, when training never ends)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None


class PeriodicCheckpoint(BaseCallback):
    """Rewrites the checkpoint in ``directory`` every ``every`` agent steps."""

    def __init__(self, directory: Path, every: int) -> None:
        super().__init__()
        self.directory, self.every = directory, every
        self.last = 0

    def _on_training_start(self) -> None:
        self.last = self.num_timesteps

    def _on_step(self) -> bool:
        if self.num_timesteps - self.last >= self.every:
            save_checkpoint(self.model, self.directory)
            self.last = self.num_timesteps
        return True


class CriticWarmup(BaseCallback):
    """Freezes the actor (and SAC's entropy coefficient) for the first ``steps`` agent steps.

    During them the agent acts with its (cloned) actor and its exploration noise, and every
    gradient step trains the critic as usual, but the actor's and the entropy coefficient's
    optimizer steps change nothing: a step pre-hook (``Optimizer.register_step_pre_hook``)
    drops their gradients (sets ``grad`` to None), and torch optimizers skip parameters without
    a gradient, so parameters and Adam moments stay as they were. Target networks keep their
    Polyak updates (a frozen actor's target stays equal to it). Counted in ``num_timesteps``,
    so a resumed run continues the same schedule.

    Why a hook: SB3 resets every learning rate from its schedule at each ``train`` call (a zeroed
    lr would not last, and Adam would still advance its moments), and ``requires_grad_(False)``
    cannot hold SAC's entropy coefficient, whose loss has no other parameter to differentiate.
    """

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = steps
        self.handles: list[RemovableHandle] = []

    def _on_training_start(self) -> None:
        if self.num_timesteps < self.steps and not self.handles:
            optimizers = [self.model.actor.optimizer]
            if getattr(self.model, "ent_coef_optimizer", None) is not None:
                optimizers.append(self.model.ent_coef_optimizer)
            self.handles = [opt.register_step_pre_hook(_drop_gradients) for opt in optimizers]

    def _on_step(self) -> bool:
        if self.handles and self.num_timesteps >= self.steps:
            self.release()
        return True

    def _on_training_end(self) -> None:
        self.release()

    def release(self) -> None:
        """Let the actor (and entropy coefficient) train again."""
        for handle in self.handles:
            handle.remove()
        self.handles = []


def _drop_gradients(optimizer: th.optim.Optimizer, args: tuple, kwargs: dict) -> None:
    for group in optimizer.param_groups:
        for parameter in group["params"]:
            parameter.grad = None


def evaluation_callback(
    model: BaseAlgorithm,
    env_id: str,
    env_kwargs: dict,
    seed: int,
    episodes: int,
    every: int,
    log_path: Path,
) -> EvalCallback:
    """SB3's EvalCallback every ``every`` agent steps, on a copy of the env sharing the
    training's normalization (EvalCallback syncs the statistics before each evaluation)."""
    eval_env: VecEnv = make_vec_env(env_id, n_envs=1, seed=seed, env_kwargs=env_kwargs)
    if model.get_vec_normalize_env() is not None:
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False)
    return EvalCallback(
        eval_env,
        n_eval_episodes=episodes,
        eval_freq=max(every // model.n_envs, 1),
        log_path=str(log_path),
        deterministic=True,
        verbose=0,
    )
