"""Behaviour cloning of a stable-baselines3 policy on DDP demonstrations, optionally with DAgger.

A short torch loop over the policy's own distribution (the ``imitation`` library cannot be
installed beside SB3 2.9 and gymnasium 1.4). What is fitted, per algorithm:

=========  =================================  =============================================
algorithm  network                            ``loss="log_prob"``
=========  =================================  =============================================
PPO        the Gaussian policy                -log pi(a | s) (``policy.get_distribution``)
SAC        the actor (tanh-squashed Gaussian) -log pi(a | s) of the squashed distribution
TD3        the deterministic actor            not available (no distribution)
=========  =================================  =============================================

``loss="mse"``, the default for all three, fits the policy's deterministic action
(``distribution.mode()``: the Gaussian mean for PPO, tanh of the mean for SAC, the actor's
output for TD3) to the demo action by mean squared error and leaves the spread of a stochastic
policy as it is (its ``log_std_init``, which then sets how much the agent explores). ``log_prob``
fits the mean and the spread: the standard deviation collapses toward the residual error, and a
DAgger round's new labels, many standard deviations away, then give huge gradients.

Actions are compared in the policy's own action scaling: SAC and TD3 actors (and PPO with
``squash_output``) act in the scaled space [-1, 1], the target is then
``policy.scale_action(clip(a, low, high))``; an unsquashed PPO Gaussian acts in env units and
is fitted to the env action itself. For the MyBot envs, whose action space is already
Box(-1, 1), ``scale_action`` is the identity; going through it keeps this correct for any box.

Observation normalization: when training uses :class:`VecNormalize`, the network sees
normalized observations. :func:`fit_observation_normalization` sets its ``obs_rms`` from the
demonstration observations before cloning, and cloning then trains on
``vec_normalize.normalize_obs(obs)``, exactly the input the agent will see. DDP demonstrations
track the reference so closely that their pose-error entries barely vary, so with statistics
fitted to them a small deviation is already clipped at VecNormalize's 10 standard deviations:
the packaged configs leave the observations unnormalized.

DAgger (Ross, Gordon and Bagnell, 2011): after the first fit, round k = 1, 2, ... rolls out
``dagger_episodes`` episodes (:func:`~mybot.agents.learning.rollout.rollout`) in which each
step executes the expert's action with probability beta_k = ``dagger_beta`` ** k and the
learner's deterministic action otherwise, labels every visited state with the expert's action
(``expert.predict``, e.g. :class:`agents.expert.DDPExpert`), adds these pairs to the data set
and re-fits for ``epochs`` more epochs, continuing from the current weights. The expert's
share keeps the early rounds' states near the expert's: a freshly cloned policy drifts away
within tens of steps, where the DDP's linear feedback saturates at the action bound and stops
being a useful label. ``obs_rms`` stays the one fitted on the demonstrations, so the inputs the
network was fitted on keep their meaning.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecNormalize
from stable_baselines3.sac.policies import SACPolicy
from stable_baselines3.td3.policies import TD3Policy

from mybot.agents.demonstrations import Demonstrations
from mybot.agents.learning.rollout import Policy, rollout

BCLoss = Literal["log_prob", "mse"]
BC_LOSSES: tuple[str, ...] = ("log_prob", "mse")


@dataclass(frozen=True)
class BehaviourCloningConfig:
    """Settings of :func:`behaviour_clone`.

    Parameters
    ----------
    epochs : int
        Passes over the data set per fit (the first fit and each DAgger re-fit).
    batch_size : int
        Transitions per gradient step (the whole set if it is smaller).
    learning_rate : float
        Adam's step size (a fresh Adam, not the algorithm's own optimizer).
    loss : {"mse", "log_prob"}
        See the module docstring ("log_prob" is not available for TD3).
    dagger_iterations : int
        DAgger rounds after the first fit (0: plain behaviour cloning).
    dagger_episodes : int
        Episodes rolled out and labelled per DAgger round.
    dagger_beta : float
        In [0, 1): round k executes the expert's action with probability ``dagger_beta ** k``.
    seed : int
        Seeds the minibatch order and the DAgger rollouts (resets, expert/learner draws).
    """

    epochs: int = 100
    batch_size: int = 256
    learning_rate: float = 1e-3
    loss: BCLoss = "mse"
    dagger_iterations: int = 0
    dagger_episodes: int = 1
    dagger_beta: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "dagger_episodes"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(
                    f"behaviour cloning {name} must be a positive integer, got {value!r}"
                )
        if not (isinstance(self.dagger_iterations, int) and self.dagger_iterations >= 0):
            raise ValueError(
                f"behaviour cloning dagger_iterations must be an integer >= 0, got "
                f"{self.dagger_iterations!r}"
            )
        if not (isinstance(self.learning_rate, int | float) and self.learning_rate > 0):
            raise ValueError(
                f"behaviour cloning learning_rate must be a positive number, got "
                f"{self.learning_rate!r}"
            )
        if not (isinstance(self.dagger_beta, int | float) and 0 <= self.dagger_beta < 1):
            raise ValueError(
                f"behaviour cloning dagger_beta must be in [0, 1), got {self.dagger_beta!r}"
            )
        if self.loss not in BC_LOSSES:
            raise ValueError(
                f"behaviour cloning loss must be one of {BC_LOSSES}, got {self.loss!r}"
            )


@dataclass
class BehaviourCloningResult:
    """What :func:`behaviour_clone` did.

    Attributes
    ----------
    losses : list of float
        Mean training loss of every epoch, over all fits in order (the curve to plot).
    fit_sizes : list of int
        Transitions in the data set at each fit (demonstrations, then after each DAgger round).
    loss : str
        The loss that was minimized.
    action_mse : float
        Mean squared error of the deterministic action on the final data set (policy scaling).
    dagger_episode_costs : list of float
        J (minus the return) of each DAgger rollout (executing the mixed policy), in order.
    """

    losses: list[float]
    fit_sizes: list[int]
    loss: str
    action_mse: float
    dagger_episode_costs: list[float] = field(default_factory=list)


def fit_observation_normalization(vec_normalize: VecNormalize, observations: np.ndarray) -> None:
    """Replace ``vec_normalize.obs_rms`` by the mean and variance of ``observations`` (M, d).

    The count is M, so later updates from the agent's own steps blend in at their share.
    Does nothing if the wrapper does not normalize observations.
    """
    if not vec_normalize.norm_obs:
        return
    observations = np.asarray(observations, dtype=np.float64)
    expected = vec_normalize.observation_space.shape
    if observations.ndim != 2 or observations.shape[1:] != expected:
        raise ValueError(
            f"observations must have shape (M, {expected[0]}) to fit VecNormalize, got "
            f"{observations.shape}"
        )
    statistics = RunningMeanStd(shape=expected)
    statistics.mean = observations.mean(axis=0)
    statistics.var = observations.var(axis=0)
    statistics.count = float(len(observations))
    vec_normalize.obs_rms = statistics


def behaviour_clone(
    model: BaseAlgorithm,
    demonstrations: Demonstrations,
    config: BehaviourCloningConfig | None = None,
    vec_normalize: VecNormalize | None = None,
    expert: Policy | None = None,
    env: gym.Env | None = None,
) -> BehaviourCloningResult:
    """Fit ``model``'s policy to the demonstrations (then DAgger rounds), in place.

    Parameters
    ----------
    model : PPO, SAC or TD3
        The agent whose policy (PPO) or actor (SAC, TD3) is trained; a TD3 actor's target
        network is then set to the cloned actor.
    demonstrations : Demonstrations
        Observations (raw, as the env returns them) and env actions.
    config : BehaviourCloningConfig, optional
        Defaults to ``BehaviourCloningConfig()``.
    vec_normalize : VecNormalize, optional
        The agent's normalization wrapper: inputs are ``vec_normalize.normalize_obs(obs)``.
        Its statistics are used as they are; fit them first with
        :func:`fit_observation_normalization`.
    expert, env : optional
        Needed for DAgger (``config.dagger_iterations > 0``): the labelling policy and a raw
        (unnormalized) env of the demonstrations' id to roll the learner out in.

    Returns
    -------
    BehaviourCloningResult

    Raises
    ------
    ValueError
        For a policy other than PPO's, SAC's or TD3's, demonstrations whose observation or
        action shape differs from the policy's, ``loss="log_prob"`` with TD3, or DAgger
        without an expert and env.
    """
    config = BehaviourCloningConfig() if config is None else config
    policy = model.policy
    loss_fn, parameters = _objective(policy, config.loss)
    observations = _check_array(
        demonstrations.observations, policy.observation_space, "observation"
    )
    actions = _check_array(demonstrations.actions, policy.action_space, "action")
    if config.dagger_iterations and (expert is None or env is None):
        raise ValueError(
            f"dagger_iterations={config.dagger_iterations} needs an expert to label states and "
            "an env to roll the learner out in (pass expert= and env=)"
        )
    optimizer = th.optim.Adam(parameters, lr=config.learning_rate)
    generator = np.random.default_rng(config.seed)

    def fit() -> list[float]:
        policy.set_training_mode(True)  # predict() in DAgger rollouts switches it off
        inputs = _to_tensor(policy, _normalized(vec_normalize, observations))
        targets = _to_tensor(policy, _policy_actions(policy, actions))
        return _fit(loss_fn, optimizer, inputs, targets, config, generator)

    losses = fit()
    fit_sizes = [len(observations)]
    episode_costs: list[float] = []
    normalize = None if vec_normalize is None else vec_normalize.normalize_obs
    for round_index in range(1, config.dagger_iterations + 1):
        beta = config.dagger_beta**round_index
        for _ in range(config.dagger_episodes):
            seed = int(generator.integers(2**31))
            labeler = _ExpertActions(expert)
            played = rollout(env, seed, model, labeler, beta, 0.0, generator, normalize)
            observations = np.concatenate([observations, played.visited])
            actions = np.concatenate([actions, played.labels])
            episode_costs.append(played.cost)
        losses += fit()
        fit_sizes.append(len(observations))
    policy.set_training_mode(False)
    if isinstance(policy, TD3Policy):
        policy.actor_target.load_state_dict(policy.actor.state_dict())
    return BehaviourCloningResult(
        losses=losses,
        fit_sizes=fit_sizes,
        loss=config.loss,
        action_mse=_action_mse(policy, _normalized(vec_normalize, observations), actions),
        dagger_episode_costs=episode_costs,
    )


LossFunction = Callable[[th.Tensor, th.Tensor], th.Tensor]


def _objective(policy: BasePolicy, loss: BCLoss) -> tuple[LossFunction, list[th.nn.Parameter]]:
    """The loss to minimize on (observations, targets) and the parameters it trains."""
    if isinstance(policy, ActorCriticPolicy):

        def distribution(obs: th.Tensor) -> Any:
            return policy.get_distribution(obs)

        parameters = list(policy.parameters())  # the value head gets no gradient
    elif isinstance(policy, SACPolicy):
        actor = policy.actor

        def distribution(obs: th.Tensor) -> Any:
            mean, log_std, kwargs = actor.get_action_dist_params(obs)
            return actor.action_dist.proba_distribution(mean, log_std, **kwargs)

        parameters = list(actor.parameters())
    elif isinstance(policy, TD3Policy):
        if loss != "mse":
            raise ValueError(
                f'TD3\'s actor is deterministic: behaviour cloning needs loss="mse", got {loss!r}'
            )
        actor = policy.actor
        return lambda obs, act: th.mean((actor(obs) - act) ** 2), list(actor.parameters())
    else:
        raise ValueError(
            f"behaviour cloning supports the policies of PPO, SAC and TD3, got "
            f"{type(policy).__name__}"
        )
    if loss == "log_prob":
        return lambda obs, act: -th.mean(distribution(obs).log_prob(act)), parameters
    return lambda obs, act: th.mean((distribution(obs).mode() - act) ** 2), parameters


def _fit(
    loss_fn: LossFunction,
    optimizer: th.optim.Optimizer,
    inputs: th.Tensor,
    targets: th.Tensor,
    config: BehaviourCloningConfig,
    generator: np.random.Generator,
) -> list[float]:
    """``config.epochs`` shuffled passes of minibatch Adam; the mean loss of each epoch."""
    size = len(inputs)
    batch = min(config.batch_size, size)
    curve = []
    for _ in range(config.epochs):
        order = th.as_tensor(generator.permutation(size))
        total = 0.0
        for start in range(0, size - batch + 1, batch):  # full batches only
            index = order[start : start + batch]
            loss = loss_fn(inputs[index], targets[index])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.item() * batch
        curve.append(total / (size - size % batch))
    return curve


class _ExpertActions:
    """The expert's own action as the label of each visited state of one episode, executed as
    it is (a :class:`~mybot.agents.learning.rollout.Labeler`)."""

    def __init__(self, expert: Policy) -> None:
        self.expert = expert
        self.state: Any = None

    def label(self, env: gym.Env, seed: int, step: int, observation: np.ndarray) -> np.ndarray:
        action, self.state = self.expert.predict(
            observation[None], self.state, np.array([step == 0]), deterministic=True
        )
        return np.asarray(action, dtype=np.float64).reshape(-1)

    def action(self, env: gym.Env, label: np.ndarray) -> np.ndarray:
        return label


def _action_mse(policy: BasePolicy, inputs: np.ndarray, actions: np.ndarray) -> float:
    """Mean squared error of the deterministic action, in the policy's action scaling."""
    with th.no_grad():
        predicted = policy._predict(_to_tensor(policy, inputs), deterministic=True)
    return float(np.mean((predicted.cpu().numpy() - _policy_actions(policy, actions)) ** 2))


def _policy_actions(policy: BasePolicy, actions: np.ndarray) -> np.ndarray:
    """Env actions in the space the policy acts in (see the module docstring)."""
    space = policy.action_space
    actions = np.clip(actions, space.low, space.high)
    return policy.scale_action(actions) if policy.squash_output else actions


def _normalized(vec_normalize: VecNormalize | None, observations: np.ndarray) -> np.ndarray:
    if vec_normalize is None:
        return observations
    return vec_normalize.normalize_obs(observations)


def _to_tensor(policy: BasePolicy, array: np.ndarray) -> th.Tensor:
    return th.as_tensor(np.asarray(array), dtype=th.float32, device=policy.device)


def _check_array(array: np.ndarray, space: gym.Space, name: str) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if array.ndim != 2 or array.shape[1:] != space.shape:
        raise ValueError(
            f"demonstration {name}s have shape {array.shape}, but the policy's {name} space "
            f"is {space}: were the demonstrations collected on another env?"
        )
    return array
