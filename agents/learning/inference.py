"""Fast deterministic inference of a :class:`~mybot.agents.learning.policy.ResidualPolicy`.

:class:`FastResidualPolicy` takes the weights out of a loaded residual policy once and acts as
SB3's ``model.predict(observation, deterministic=True)`` does, in numpy, without SB3's per-call
work (tensor conversion, training-mode switch, space checks):

    action = clip(mean_k [K_k (x - x*) + s_k * MLP_k((o - m_k) / d_k)] / residual_scale, -1, 1)

over the k members of the policy's network (k = 1 for a single
:class:`~mybot.agents.learning.policy.ResidualNetwork`). The members' layers are stacked into
(k, out, in) arrays, so each layer of the whole ensemble is one batched matrix product on
activations (k, width, n), for one observation (n = 1) or a vector env's batch of n. As in the
torch network, the MLP runs in float32 on the float32-rounded observation and the linear part
in float64 on the observation as given; the MLP's sums run in another order than torch's
kernels, so its actions equal SB3's to float32 round-off.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from torch import nn

from mybot.agents.learning.policy import ResidualEnsemble, ResidualPolicy
from mybot_env.envs.reference_residual import STATE_ERROR

_EXP_CAP = np.float32(80)


class FastResidualPolicy:
    """The deterministic action of ``policy`` (a :class:`ResidualPolicy`), with SB3's
    ``predict`` signature (module docstring). It copies the weights: later training of
    ``policy`` does not change it.

    Raises
    ------
    ValueError
        If ``policy`` is not a :class:`ResidualPolicy`.
    """

    def __init__(self, policy: ResidualPolicy) -> None:
        if not isinstance(policy, ResidualPolicy):
            raise ValueError(
                f"FastResidualPolicy takes a ResidualPolicy, got a {type(policy).__name__}: "
                "act with the SB3 model's own predict"
            )
        network = policy.network
        members = list(network.members) if isinstance(network, ResidualEnsemble) else [network]
        linears = [
            [layer for layer in member.mlp if isinstance(layer, nn.Linear)] for member in members
        ]

        def stacked(values: list[Any]) -> np.ndarray:
            return np.ascontiguousarray(np.stack([value.detach().numpy() for value in values]))

        self.observation_dim = network.observation_dim
        self.residual_scale = policy.residual_scale
        self._mean = stacked([member.observation_mean for member in members])[:, :, None]
        self._std = stacked([member.observation_std for member in members])[:, :, None]
        self._layers = [
            (
                stacked([layer.weight for layer in row]),
                stacked([layer.bias for layer in row])[..., None],
            )
            for row in zip(*linears, strict=True)
        ]
        self._label_std = stacked([member.label_std for member in members])[:, :, None]
        # The mean of the members' linear parts is that of their mean gain: (mean_k K_k)(x - x*).
        self._feedback = np.ascontiguousarray(
            np.mean([member.feedback.numpy() for member in members], axis=0).T
        )
        self._low = np.asarray(policy.action_space.low)
        self._high = np.asarray(policy.action_space.high)

    def residual(self, observations: np.ndarray) -> np.ndarray:
        """The network's residual torque rates (n, 7) in Nm/s of observations
        (n, observation_dim), float64 (the mean over members of the module docstring's sum)."""
        hidden = (observations.astype(np.float32).T[None] - self._mean) / self._std
        *layers, (weight, bias) = self._layers
        for layer_weight, layer_bias in layers:
            hidden = np.matmul(layer_weight, hidden)
            hidden += layer_bias
            hidden = _silu(hidden)
        output = np.matmul(weight, hidden)
        output += bias
        output *= self._label_std
        mlp = output.astype(np.float64).sum(axis=0).T
        mlp /= len(output)
        return observations[:, STATE_ERROR] @ self._feedback + mlp

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """SB3's ``predict``: the actions (7,) of one observation (observation_dim,) or (n, 7)
        of a batch (n, observation_dim), float64, and ``state`` unchanged.

        Raises
        ------
        ValueError
            For a stochastic call (``deterministic=False``), or an observation of another
            shape than (observation_dim,) or (n, observation_dim).
        """
        if not deterministic:
            raise ValueError(
                "FastResidualPolicy gives the deterministic action only: sample stochastic "
                "actions with the SB3 model's predict(..., deterministic=False)"
            )
        observations = np.asarray(observation, dtype=np.float64)
        single = observations.ndim == 1
        if observations.shape[-1:] != (self.observation_dim,) or observations.ndim > 2:
            raise ValueError(
                f"observations must have shape ({self.observation_dim},) or "
                f"(n, {self.observation_dim}), got {observations.shape}"
            )
        batch = observations[None] if single else observations
        actions = self.residual(batch)
        actions /= self.residual_scale
        np.maximum(actions, self._low, out=actions)  # SB3 clips to the action space
        np.minimum(actions, self._high, out=actions)
        return (actions[0] if single else actions), state


def _silu(hidden: np.ndarray) -> np.ndarray:
    """SiLU, h / (1 + exp(-h)), of float32 ``hidden`` (overwritten with the result); exp's
    argument capped at 80 (finite in float32) leaves the far-negative values ~0."""
    denominator = np.negative(hidden)
    np.minimum(denominator, _EXP_CAP, out=denominator)
    np.exp(denominator, out=denominator)
    denominator += 1
    return np.divide(hidden, denominator, out=hidden)
