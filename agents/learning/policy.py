"""Learned reach policies on the reference-residual env: linear feedback plus an MLP.

They act on ``gym.make(..., reference_residual=True)``
(:mod:`mybot_env.envs.reference_residual`), whose action is a torque-rate residual r on top of
the reference's feedforward u*_i, and output

    r(o) = K (x - x*) + s * MLP((o - m) / d),      action = r / residual_scale,

with K a constant 7 x 21 feedback gain on the observed joint-space reference error (fitted to
the DDP's time-varying gains, :func:`mean_feedback_gain`), m and d the observation mean and
spread of the training data and s the spread of the labels (all stored in the network, so it
takes raw observations); an entry the MLP is kept from has d = inf (its input is 0), and a
network without feedback has K = 0. The linear term gives every task a stable tracking loop
from the first fit on; the MLP learns the correction that turns tracking the reference into
the DDP optimum's behaviour, as a function of the task (p0, pN), the phase and the state.

An ensemble (:class:`ResidualEnsemble`) acts with the mean residual of several such networks,
trained with different seeds: on reaches none of them was trained on, their errors are partly
independent, and the mean's is smaller.

:class:`ResidualPolicy` is the SB3 (PPO) policy around such a network: its deterministic action is
``network(o) / residual_scale`` (SB3 clips it to [-1, 1]), with a state-independent Gaussian
log-std and a small value MLP, so ``mybot train --algo ppo --init DIR`` fine-tunes it with PPO.
:func:`save_policy` writes a policy directory in the one format of every shipped policy, that of
``mybot train`` (:mod:`mybot.agents.training.artifacts`: ``model.zip`` and ``run.json``);
:func:`load_policy` reads it back and :func:`policy_network` takes the network out of it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.distributions import DiagGaussianDistribution, Distribution
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

import mybot_env  # noqa: F401  (registers the env ids)
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID
from mybot.agents.training.artifacts import MODEL_FILE, POLICY_LAYOUT, RunRecord, built_by
from mybot_env.envs.reference_residual import RESIDUAL_OBSERVATION_DIM, STATE_ERROR
from mybot_env.model import CONTROL_DIM

STATE_DIM = STATE_ERROR.stop - STATE_ERROR.start


class ResidualNetwork(nn.Module):
    """r(o) = K (x - x*) + s * MLP((o - m) / d) in Nm/s (module docstring), of observations of
    size ``observation_dim`` (:func:`mybot_env.envs.reference_residual.residual_observation_dim`).
    """

    def __init__(
        self, hidden: tuple[int, ...] = (256, 256), observation_dim: int = RESIDUAL_OBSERVATION_DIM
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = observation_dim
        for size in hidden:
            layers += [nn.Linear(width, size), nn.SiLU()]
            width = size
        layers.append(nn.Linear(width, CONTROL_DIM))
        self.mlp = nn.Sequential(*layers)
        self.register_buffer("feedback", th.zeros(CONTROL_DIM, STATE_DIM, dtype=th.float64))
        self.register_buffer("observation_mean", th.zeros(observation_dim))
        self.register_buffer("observation_std", th.ones(observation_dim))
        self.register_buffer("label_std", th.ones(CONTROL_DIM))

    def set_statistics(
        self,
        feedback: np.ndarray,
        observations: np.ndarray,
        labels: np.ndarray,
        seen: np.ndarray | None = None,
    ) -> None:
        """Fix K and the normalization from training data (before fitting the MLP).

        ``seen`` (a boolean mask of the observation's entries, default all) keeps the MLP to
        the entries it marks: the others get an infinite spread, so the MLP's input there is
        0 whatever they hold."""
        spread = observations.std(0) + 1e-8
        if seen is not None:
            spread = np.where(seen, spread, np.inf)
        self.feedback.copy_(th.as_tensor(feedback, dtype=th.float64))
        self.observation_mean.copy_(th.as_tensor(observations.mean(0), dtype=th.float32))
        self.observation_std.copy_(th.as_tensor(spread, dtype=th.float32))
        residual = labels - self.linear_part(observations)
        self.label_std.copy_(th.as_tensor(residual.std(0) + 1e-8, dtype=th.float32))

    @property
    def observation_dim(self) -> int:
        """The size of the observations it takes (that of its normalization statistics)."""
        return self.observation_mean.numel()

    def linear_part(self, observations: np.ndarray) -> np.ndarray:
        """K (x - x*) of observations (n, observation_dim), in float64."""
        return observations[:, STATE_ERROR] @ self.feedback.numpy().T

    def normalized_mlp(self, observations: th.Tensor) -> th.Tensor:
        """The MLP's output in units of the label spread (what the loss compares)."""
        return self.mlp((observations - self.observation_mean) / self.observation_std)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        """Residual torque rates (n, 7) in Nm/s of raw observations (n, observation_dim),
        float64."""
        linear = observations.double()[:, STATE_ERROR] @ self.feedback.T
        return linear + (self.normalized_mlp(observations.float()) * self.label_std).double()


class ResidualEnsemble(nn.Module):
    """The mean residual of ``members`` :class:`ResidualNetwork` networks of one architecture, each
    with its own gain, statistics and MLP (module docstring)."""

    def __init__(
        self,
        hidden: tuple[int, ...],
        members: int,
        observation_dim: int = RESIDUAL_OBSERVATION_DIM,
    ) -> None:
        super().__init__()
        if members < 2:
            raise ValueError(f"an ensemble needs at least 2 members, got {members}")
        self.members = nn.ModuleList(
            ResidualNetwork(hidden, observation_dim) for _ in range(members)
        )

    @property
    def observation_dim(self) -> int:
        """The size of the observations its members take."""
        return self.members[0].observation_dim

    def forward(self, observations: th.Tensor) -> th.Tensor:
        """The members' mean residual torque rates (n, 7) in Nm/s, float64."""
        return th.stack([member(observations) for member in self.members]).mean(0)


def network_residuals(
    network: ResidualNetwork | ResidualEnsemble, observations: np.ndarray
) -> np.ndarray:
    """``network``'s residual torque rates (n, 7) in Nm/s of observations (n, observation_dim),
    without gradients."""
    with th.no_grad():
        return network(th.as_tensor(observations, dtype=th.float64)).numpy()


def mean_feedback_gain(gains: list[np.ndarray], window: slice = slice(20, 150)) -> np.ndarray:
    """K: the DDP feedback gains K_i (each (N, 7, 21)) averaged over tasks and the steps of
    ``window``, away from the start and from the terminal cost's end-game gains."""
    return np.mean([np.asarray(k)[window].mean(0) for k in gains], axis=0)


class ResidualPolicy(ActorCriticPolicy):
    """SB3's actor-critic policy whose action mean is ``network(o) / residual_scale``.

    ``network`` is a :class:`ResidualNetwork` (``members`` 1) or a :class:`ResidualEnsemble` of
    ``members`` networks (one policy acting with their mean residual), of hidden sizes
    ``hidden``, on raw observations: it normalizes inside, so the policy needs no VecNormalize,
    and its float64 linear part sees the observations as given (they skip SB3's float32
    preprocessing). The Gaussian's log-std is one parameter per action, starting at
    ``log_std_init``; the value head is an MLP of sizes ``value_hidden`` on the observations
    normalized with the (first) network's statistics.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Any,
        hidden: tuple[int, ...] = (256, 256),
        members: int = 1,
        residual_scale: float = 1.0,
        value_hidden: tuple[int, ...] = (64, 64),
        log_std_init: float = -3.0,
        **kwargs: Any,
    ) -> None:
        if kwargs.get("use_sde"):
            raise ValueError("ResidualPolicy has a state-independent log-std: use_sde must be off")
        if not (isinstance(observation_space, spaces.Box) and len(observation_space.shape) == 1):
            raise ValueError(
                f"ResidualPolicy acts on flat Box observations, got {observation_space}"
            )
        if residual_scale <= 0:
            raise ValueError(f"residual_scale must be positive, got {residual_scale}")
        self.hidden = tuple(hidden)
        self.members = members
        self.residual_scale = float(residual_scale)
        self.value_hidden = tuple(value_hidden)
        kwargs.pop("use_sde", None)
        super().__init__(
            observation_space, action_space, lr_schedule, log_std_init=log_std_init, **kwargs
        )

    def _build(self, lr_schedule: Any) -> None:
        """The network, the log-std, the value MLP and the optimizer over all their parameters."""
        size = self.observation_space.shape[0]
        self.network = (
            ResidualNetwork(self.hidden, size)
            if self.members == 1
            else ResidualEnsemble(self.hidden, self.members, size)
        )
        if not isinstance(self.action_dist, DiagGaussianDistribution):
            raise ValueError(f"ResidualPolicy needs a Box action space, got {self.action_space}")
        self.log_std = nn.Parameter(th.full((CONTROL_DIM,), float(self.log_std_init)))
        layers: list[nn.Module] = []
        width = size
        for layer in self.value_hidden:
            layers += [nn.Linear(width, layer), nn.Tanh()]
            width = layer
        self.value_net = nn.Sequential(*layers, nn.Linear(width, 1))
        self.optimizer = self.optimizer_class(
            self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            hidden=self.hidden,
            members=self.members,
            residual_scale=self.residual_scale,
            value_hidden=self.value_hidden,
        )
        return data

    def action_mean(self, observations: th.Tensor) -> th.Tensor:
        """``network(o) / residual_scale`` (n, 7), float64, of raw observations (n, d)."""
        return self.network(observations) / self.residual_scale

    def get_distribution(self, obs: th.Tensor) -> Distribution:
        return self.action_dist.proba_distribution(self.action_mean(obs), self.log_std)

    def predict_values(self, obs: th.Tensor) -> th.Tensor:
        first = self.network.members[0] if self.members > 1 else self.network
        normalized = (obs.float() - first.observation_mean) / first.observation_std
        return self.value_net(normalized)

    def forward(
        self, obs: th.Tensor, deterministic: bool = False
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        distribution = self.get_distribution(obs)
        actions = distribution.get_actions(deterministic=deterministic)
        return actions, self.predict_values(obs), distribution.log_prob(actions)

    def evaluate_actions(
        self, obs: th.Tensor, actions: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        distribution = self.get_distribution(obs)
        return self.predict_values(obs), distribution.log_prob(actions), distribution.entropy()

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return self.get_distribution(observation).get_actions(deterministic=deterministic)


def residual_model(
    network: ResidualNetwork | ResidualEnsemble,
    env_id: str,
    env_kwargs: dict[str, Any],
    log_std_init: float = -3.0,
    **ppo_kwargs: Any,
) -> PPO:
    """A PPO agent on ``gym.make(env_id, **env_kwargs)`` whose policy holds a copy of
    ``network`` (``env_kwargs["residual_scale"]`` divides its residual).

    Raises
    ------
    ValueError
        If the env keywords lack ``residual_scale``, or the network's observation size is not
        the env's.
    """
    if "residual_scale" not in env_kwargs:
        raise ValueError(
            f"env_kwargs {env_kwargs} lack residual_scale: a residual policy acts on "
            "gym.make(..., reference_residual=True, residual_scale=S)"
        )
    env = gym.make(env_id, **env_kwargs)
    size = env.observation_space.shape[0]
    if network.observation_dim != size:
        env.close()
        raise ValueError(
            f"the network takes observations of size {network.observation_dim}, "
            f"{env_id} with {env_kwargs} observes {size}"
        )
    ensemble = isinstance(network, ResidualEnsemble)
    first = network.members[0] if ensemble else network
    hidden = tuple(layer.out_features for layer in first.mlp[:-1] if isinstance(layer, nn.Linear))
    model = PPO(
        ResidualPolicy,
        env,
        policy_kwargs={
            "hidden": hidden,
            "members": len(network.members) if ensemble else 1,
            "residual_scale": float(env_kwargs["residual_scale"]),
            "log_std_init": log_std_init,
        },
        device="cpu",
        **ppo_kwargs,
    )
    model.policy.network.load_state_dict(network.state_dict())
    return model


def save_policy(
    network: ResidualNetwork | ResidualEnsemble,
    env_kwargs: dict[str, Any],
    directory: Path | str,
    record: dict[str, Any],
    env_id: str = TASK_FAMILY_ENV_ID,
) -> Path:
    """Write ``network`` as a policy directory: ``model.zip`` (PPO with a
    :class:`ResidualPolicy` holding it) and ``run.json`` (the run record, whose ``built_by``
    is ``record`` with the command, commit, seeds and package versions filled in where it
    lacks them, machine paths made portable; see
    :func:`mybot.agents.training.artifacts.built_by`). Returns ``directory``.

    Raises
    ------
    ValueError
        As :func:`residual_model`.
    """
    directory = Path(directory)
    model = residual_model(network, env_id, env_kwargs)
    directory.mkdir(parents=True, exist_ok=True)
    provenance = built_by(**record)
    seeds = provenance["seeds"]
    model.save(directory / MODEL_FILE)
    RunRecord(
        algo="ppo",
        env_id=env_id,
        env_kwargs=dict(env_kwargs),
        seed=int(seeds[0]) if seeds else 0,
        total_timesteps=0,
        warm_start="none",
        demos=None,
        config_file=None,
        hyperparameters={"env_kwargs": dict(env_kwargs), "normalize": False},
        checkpoint_freq=0,
        eval_freq=0,
        eval_episodes=0,
        versions=provenance["versions"],
        status="finished",
        built_by=provenance,
    ).write(directory)
    return directory


def load_policy(directory: Path | str) -> PPO:
    """The SB3 model of the policy directory ``directory`` (``model.policy`` holds the
    network of a residual policy; :func:`policy_network`).

    Raises
    ------
    ValueError
        If ``directory`` is not a policy directory, or its ``run.json`` or ``model.zip`` is
        corrupted (the message names the file).
    """
    from mybot.agents.training.loading import load_trained

    return load_trained(Path(directory), device="cpu").model


def policy_network(model: PPO) -> ResidualNetwork | ResidualEnsemble:
    """The residual network (or ensemble) inside ``model``'s policy, for further fitting.

    Raises
    ------
    ValueError
        If the model's policy is not a :class:`ResidualPolicy`.
    """
    if not isinstance(model.policy, ResidualPolicy):
        raise ValueError(
            f"the model's policy is a {type(model.policy).__name__}, not a ResidualPolicy: "
            f"it holds no residual network ({POLICY_LAYOUT})"
        )
    return model.policy.network
