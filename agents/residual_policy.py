"""A learned reach policy on the reference-residual env: linear feedback plus an MLP.

It acts on ``gym.make(..., reference_residual=True)``
(:mod:`mybot_env.envs.reference_residual`), whose action is a torque-rate residual r on top of
the reference's feedforward u*_i, and outputs

    r(o) = K (x - x*) + s * MLP((o - m) / d),      action = r / residual_scale,

with K a constant 7 x 21 feedback gain on the observed joint-space reference error (fitted to
the DDP's time-varying gains, :func:`mean_feedback_gain`), m and d the observation mean and
spread of the training data and s the spread of the labels (all stored in the network, so
``predict`` takes raw observations). The linear term gives every task a stable tracking loop
from the first fit on; the MLP learns the correction that turns tracking the reference into
the DDP optimum's behaviour, as a function of the task (p0, pN), the phase and the state.

:class:`ResidualReachPolicy` has SB3's ``predict``, so every evaluation and benchmark of this
package (and :func:`mybot.agents.benchmark.benchmark_policy`) scores it like an SB3 model.
A policy directory holds ``policy.pt`` (weights and statistics) and ``policy.json`` (its
architecture, env and training record); :func:`load_residual_policy` reads it back.

An ensemble (:func:`ensemble_policy`, ``mybot ensemble``) acts with the mean residual of several
such networks, distilled with different seeds: on reaches none of them was trained on, their
errors are partly independent, and the mean's is smaller. It is saved and loaded the same way.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium.envs.registration import parse_env_id

from mybot.agents.learning.policy import ResidualEnsemble, ResidualNetwork, network_residuals
from mybot_env.envs.reference_residual import residual_observation_dim

POLICY_WEIGHTS = "policy.pt"
POLICY_RECORD = "policy.json"


@dataclass
class PolicyRecord:
    """``policy.json``: what the policy acts in and how it was trained; ``members`` > 1 for a
    :class:`ResidualEnsemble`."""

    env_id: str
    env_kwargs: dict[str, Any]
    hidden: list[int]
    training: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)
    members: int = 1

    @property
    def observation_dim(self) -> int:
        """The size of the observations of the env the record's keywords make."""
        return residual_observation_dim(self.env_kwargs.get("joint_range_observation", False))

    def network(self) -> ResidualNetwork | ResidualEnsemble:
        """An untrained network of this record's architecture."""
        if self.members == 1:
            return ResidualNetwork(tuple(self.hidden), self.observation_dim)
        return ResidualEnsemble(tuple(self.hidden), self.members, self.observation_dim)


class ResidualReachPolicy:
    """A :class:`ResidualNetwork` with SB3's ``predict`` on the reference-residual env."""

    def __init__(self, network: ResidualNetwork | ResidualEnsemble, record: PolicyRecord) -> None:
        self.network = network.eval()
        self.record = record
        self.residual_scale = float(record.env_kwargs["residual_scale"])

    def residual(self, observations: np.ndarray) -> np.ndarray:
        """Residual torque rates (n, 7) in Nm/s of observations (n, observation_dim)."""
        return network_residuals(self.network, observations)

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """Actions for one observation (d,) or a batch (n, d), clipped to [-1, 1] like SB3's,
        with d the observation size of the env of the record's keywords.

        Raises ``ValueError`` for an observation that is not that env's.
        """
        observation = np.asarray(observation, dtype=float)
        single = observation.ndim == 1
        batch = observation[None] if single else observation
        size = self.network.observation_dim
        if batch.ndim != 2 or batch.shape[1] != size:
            raise ValueError(
                f"observations must have shape ({size},) or (n, {size}) (gym.make(..., "
                f"**{self.record.env_kwargs})), got {observation.shape}"
            )
        action = np.clip(self.residual(batch) / self.residual_scale, -1.0, 1.0)
        return (action[0] if single else action), None

    def save(self, directory: Path | str) -> Path:
        """Write ``policy.pt`` and ``policy.json`` into ``directory`` (atomically each)."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        weights = directory / POLICY_WEIGHTS
        th.save(self.network.state_dict(), weights.with_suffix(".tmp"))
        os.replace(weights.with_suffix(".tmp"), weights)
        record = directory / POLICY_RECORD
        record.with_suffix(".tmp").write_text(json.dumps(asdict(self.record), indent=2) + "\n")
        os.replace(record.with_suffix(".tmp"), record)
        return directory


def weights_digest(directory: Path | str) -> str:
    """SHA-256 of the ``policy.pt`` saved in ``directory``: which weights a record was built on."""
    return hashlib.sha256((Path(directory) / POLICY_WEIGHTS).read_bytes()).hexdigest()


def is_residual_policy_dir(directory: Path | str) -> bool:
    """Whether ``directory`` holds a saved :class:`ResidualReachPolicy`."""
    directory = Path(directory)
    return (directory / POLICY_RECORD).is_file() and (directory / POLICY_WEIGHTS).is_file()


def load_residual_policy(directory: Path | str) -> ResidualReachPolicy:
    """The policy saved in ``directory``.

    Raises
    ------
    ValueError
        If ``directory`` lacks ``policy.json`` or ``policy.pt``, or they do not fit together.
    """
    directory = Path(directory)
    if not is_residual_policy_dir(directory):
        raise ValueError(
            f"{directory} holds no residual reach policy ({POLICY_RECORD} and {POLICY_WEIGHTS})"
        )
    try:
        record = PolicyRecord(**json.loads((directory / POLICY_RECORD).read_text()))
        network = record.network()
        network.load_state_dict(th.load(directory / POLICY_WEIGHTS, weights_only=True))
    except (TypeError, ValueError, json.JSONDecodeError, RuntimeError) as error:
        raise ValueError(f"{directory}: not a loadable residual reach policy: {error}") from error
    return ResidualReachPolicy(network, record)


def ensemble_policy(members: Sequence[Path | str]) -> ResidualReachPolicy:
    """The :class:`ResidualEnsemble` of the single policies that ``members`` name: a policy
    directory, or ``DIR:K`` for member K (from 0) of the ensemble saved in DIR.

    Its record keeps each member's source, the SHA-256 of the weights it came from and its
    training record.

    Raises
    ------
    ValueError
        For fewer than two members, a name that holds no loadable policy, an ensemble named
        without ``:K`` or a K it does not have, or members that differ in env (other than its
        version: the ensemble acts in the newest), env keywords or architecture.
    """
    from mybot.agents.collection import package_versions

    if len(members) < 2:
        raise ValueError(f"an ensemble needs at least 2 member policies, got {len(members)}")
    loaded = [named_policy(str(name)) for name in members]
    first = loaded[0][0].record
    for name, (member, _) in zip(members, loaded, strict=True):
        record = member.record
        if (_env_name(record.env_id), record.env_kwargs, record.hidden) != (
            _env_name(first.env_id),
            first.env_kwargs,
            first.hidden,
        ):
            raise ValueError(
                f"{name} acts in {record.env_id} {record.env_kwargs} with hidden "
                f"{record.hidden}, {members[0]} in {first.env_id} {first.env_kwargs} with "
                f"hidden {first.hidden}: members must agree (versions of one env may mix)"
            )
    env_id = max((member.record.env_id for member, _ in loaded), key=_env_version)
    network = ResidualEnsemble(tuple(first.hidden), len(loaded), first.observation_dim)
    for slot, (member, _) in zip(network.members, loaded, strict=True):
        slot.load_state_dict(member.network.state_dict())
    record = PolicyRecord(
        env_id=env_id,
        env_kwargs=dict(first.env_kwargs),
        hidden=list(first.hidden),
        training={
            "method": "mean residual of the members",
            "members": [source for _, source in loaded],
        },
        versions=package_versions(),
        members=len(loaded),
    )
    return ResidualReachPolicy(network, record)


def _env_name(env_id: str) -> tuple[str | None, str]:
    """The env id's namespace and name, without its version (Gymnasium's own parse):
    ``MyBotArmReach-v1`` -> ``MyBotArmReach``. Versions of one env share their spaces (v1 of
    the reach env changes only which posture its IK ends at), so members trained on either can
    be averaged."""
    namespace, name, _ = parse_env_id(env_id)
    return namespace, name


def _env_version(env_id: str) -> int:
    """The version number of an env id (0 without one)."""
    return parse_env_id(env_id)[2] or 0


def named_policy(name: str) -> tuple[ResidualReachPolicy, dict[str, Any]]:
    """The single policy that ``name`` names (a policy directory, or ``DIR:K``: member K of the
    ensemble in DIR) and where it came from: ``source`` (the name), ``sha256`` (of the weights
    file read), ``training`` and, for a member, ``member_of`` and ``member_sha256`` (the
    member's own source and weights digest, from the ensemble's record).

    Raises
    ------
    ValueError
        If the name holds no loadable policy, names an ensemble without ``:K``, or a K that
        its ensemble does not have.
    """
    directory, index = Path(name), None
    if not is_residual_policy_dir(directory) and ":" in name:
        path, _, position = name.rpartition(":")
        if position.isdigit():
            directory, index = Path(path), int(position)
    policy = load_residual_policy(directory)
    record = policy.record
    if index is None:
        if record.members != 1:
            raise ValueError(
                f"{name} is itself an ensemble of {record.members}; name its members as "
                f"{name}:K, K from 0 to {record.members - 1}"
            )
        return policy, {
            "source": name,
            "sha256": weights_digest(directory),
            "training": record.training,
        }
    if record.members == 1 or index >= record.members:
        raise ValueError(
            f"{name}: {directory} holds "
            + ("a single policy, name it without :K" if record.members == 1
               else f"an ensemble of {record.members}, K must be below {record.members}")
        )  # fmt: skip
    source = record.training["members"][index]
    single = PolicyRecord(
        env_id=record.env_id,
        env_kwargs=dict(record.env_kwargs),
        hidden=list(record.hidden),
        training=source["training"],
        versions=record.versions,
    )
    entry = {
        "source": name,
        "sha256": weights_digest(directory),
        "member_of": source["source"],
        "member_sha256": source["sha256"],
        "training": source["training"],
    }
    return ResidualReachPolicy(policy.network.members[index], single), entry
