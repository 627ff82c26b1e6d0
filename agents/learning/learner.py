"""The learner: a :class:`~mybot.agents.learning.policy.ResidualNetwork` regressed onto labels.

The network is r(o) = K (x - x*) + s * MLP((o - m) / d). Its linear part's gain K is the mean
of the DDP plans' feedback gains (:func:`~mybot.agents.learning.policy.mean_feedback_gain`),
and m, d and s the statistics of the first data set (:func:`set_statistics`); :func:`fit` then
fits the MLP alone by mean squared error on the remainder, in units of its spread s, and keeps
K and the statistics, so a later round only moves the MLP.

An ensemble (:func:`combine`) is the mean of members trained from different seeds; its members
are fitted one by one (:func:`members`). All randomness of a unit of work (a network's
initialization, a fit's batch order, a rollout's noise) comes from :func:`randomness` of the
run's seed and the unit's place in the run, so every unit gives the same result however the
run was split, interrupted or spread over workers.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from tqdm.auto import tqdm

from mybot.agents.learning.dataset import Samples
from mybot.agents.learning.labelers import ExpertPlan
from mybot.agents.learning.policy import (
    ResidualEnsemble,
    ResidualNetwork,
    mean_feedback_gain,
    network_residuals,
)


def randomness(seed: int, *stream: int) -> tuple[th.Generator, np.random.Generator]:
    """Seed torch's global generator (which initializes networks) from ``(seed, *stream)``
    alone, run torch on one thread (small batches: more threads only contend with the env and
    the workers, and one thread keeps a fit's round-off fixed), and return a torch generator
    (a fit's batch order) and a numpy generator (a rollout's mix and noise) of that stream."""
    value = int(np.random.SeedSequence([seed, *stream]).generate_state(1, np.uint64)[0] >> 1)
    th.set_num_threads(1)
    th.manual_seed(value)
    return th.Generator().manual_seed(value), np.random.default_rng([seed, *stream])


def new_network(hidden: Sequence[int], observation_dim: int, seed: int) -> ResidualNetwork:
    """An untrained network, its MLP initialized from ``seed``."""
    randomness(seed)
    return ResidualNetwork(tuple(hidden), observation_dim)


def set_statistics(
    network: ResidualNetwork,
    plans: Sequence[ExpertPlan],
    data: Samples,
    feedback: bool = True,
    seen: np.ndarray | None = None,
) -> None:
    """Fix the network's K (the mean gain of ``plans``, or 0 without ``feedback``) and
    normalization (of ``data``; the MLP sees the entries of the mask ``seen``, default all)."""
    gain = mean_feedback_gain([plan.gains for plan in plans])
    network.set_statistics(
        gain if feedback else np.zeros_like(gain), data.observations, data.labels, seen
    )


def fit(
    network: ResidualNetwork,
    data: Samples,
    epochs: int,
    learning_rate: float,
    batch_size: int,
    generator: th.Generator,
    progress: bool = True,
) -> float:
    """Mean-squared-error epochs (Adam) on the MLP's part of the labels, in units of the label
    spread; returns the final training loss."""
    inputs = th.as_tensor(data.observations, dtype=th.float32)
    targets = th.as_tensor(
        (data.labels - network.linear_part(data.observations)) / network.label_std.numpy(),
        dtype=th.float32,
    )
    optimizer = th.optim.Adam(network.mlp.parameters(), lr=learning_rate)
    network.train()
    for _ in tqdm(range(epochs), desc="fit", unit="epoch", leave=False, disable=not progress):
        order = th.randperm(len(inputs), generator=generator)
        for start in range(0, len(inputs), batch_size):
            batch = order[start : start + batch_size]
            loss = ((network.normalized_mlp(inputs[batch]) - targets[batch]) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    network.eval()
    with th.no_grad():
        return float(((network.normalized_mlp(inputs) - targets) ** 2).mean())


def members(network: ResidualNetwork | ResidualEnsemble) -> list[ResidualNetwork]:
    """The networks a fit changes: an ensemble's members, or the network itself."""
    return list(network.members) if isinstance(network, ResidualEnsemble) else [network]


def combine(networks: Sequence[ResidualNetwork], hidden: Sequence[int]) -> ResidualEnsemble:
    """The ensemble of ``networks`` (copies; one architecture ``hidden``, at least two)."""
    ensemble = ResidualEnsemble(tuple(hidden), len(networks), networks[0].observation_dim)
    for slot, network in zip(ensemble.members, networks, strict=True):
        slot.load_state_dict(network.state_dict())
    return ensemble.eval()


class NetworkPolicy:
    """A network acting on the reference-residual env through SB3's ``predict``: the residual
    in units of ``residual_scale``, clipped to the action bounds."""

    def __init__(self, network: ResidualNetwork | ResidualEnsemble, residual_scale: float) -> None:
        self.network = network.eval()
        self.residual_scale = residual_scale

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        batch = np.atleast_2d(np.asarray(observation, dtype=float))
        action = np.clip(network_residuals(self.network, batch) / self.residual_scale, -1, 1)
        return (action[0] if np.ndim(observation) == 1 else action), state
