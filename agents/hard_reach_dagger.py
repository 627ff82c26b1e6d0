"""DAgger on the reaches where a policy meets its joint ranges, labelled by the DDP-MPC expert.

On held-out reaches a distilled policy (or an ensemble of them) costs close to the optimum on
most reaches, and its excess sits in a few: there it drifts along the arm's self-motion, which
eq. (7)'s pose term does not weigh, into a joint's range barrier, and the barrier's term of J
alone can be several times the optimum's whole J. Such reaches are a few in a hundred, so
DAgger on random reaches (:mod:`mybot.agents.fresh_dagger`) shows a policy few of them.
:func:`hard_reach_dagger` looks for them:

1. **Screening.** Roll the policy out on ``screen_tasks`` train reaches from train index
   ``first_task`` on (reaches its training has not used) and score each by the joint-range
   term of its J.
2. **Hard and anchor reaches.** The reaches where it met a range (a joint-range cost above
   zero), at most ``hard_tasks`` of them, largest cost first, are the hard set;
   ``anchor_tasks`` of the others, drawn at random, are the anchor set.
3. **Rounds.** Each of ``rounds`` rounds rolls the current policy out on the hard set, labels
   every state it visits with the residual the DDP-MPC expert would apply there
   (:func:`~mybot.agents.fresh_dagger.learner_rollout`), adds them to the hard data, and fits
   every member's MLP (``epochs`` at ``learning_rate``) on the hard data and the anchor states.
   An anchor state's label is the member's own residual there before any fitting, so the fit
   changes a member where it met a range and keeps it where it was already near the optimum
   (the role of the prior term in TD3+BC). The members' gains and normalizations stay theirs.

It works on one policy or on an ensemble (:class:`~mybot.agents.residual_policy
.ResidualEnsemble`): an ensemble's rollouts are the ensemble's own (its mean residual acts),
and each member is fitted on the same data. The result is saved in ``out`` in the prior's format
after every round, its record holding the screening, the hard reaches and each round's
joint-range cost on them before that round's fit.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from mybot.agents.collection import package_versions
from mybot.agents.distillation import fit, residual_env, training_randomness
from mybot.agents.expert import DDPExpert
from mybot.agents.fresh_dagger import Rollout, learner_rollout
from mybot.agents.parallel import map_units
from mybot.agents.residual_policy import (
    PolicyRecord,
    ResidualEnsemble,
    ResidualNetwork,
    ResidualReachPolicy,
    load_residual_policy,
    network_residuals,
    weights_digest,
)
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID, split_seeds

METHOD = "DAgger on the reaches where it meets a joint range, MPC labels, self-anchored"

UNIT_TASKS = 10
"""Reaches per parallel unit."""


@dataclass(frozen=True)
class HardReachDaggerConfig:
    """Settings of :func:`hard_reach_dagger` (module docstring)."""

    first_task: int = 2500
    screen_tasks: int = 1600
    hard_tasks: int = 120
    anchor_tasks: int = 300
    rounds: int = 3
    epochs: int = 10
    learning_rate: float = 1e-4
    batch_size: int = 256
    seed: int = 0

    def __post_init__(self) -> None:
        if self.first_task < 0 or self.screen_tasks < 1:
            raise ValueError(
                f"first_task must be >= 0 and screen_tasks >= 1, got first_task="
                f"{self.first_task}, screen_tasks={self.screen_tasks}"
            )
        if self.hard_tasks < 1 or self.anchor_tasks < 0:
            raise ValueError(
                f"hard_tasks must be >= 1 and anchor_tasks >= 0, got {self.hard_tasks} and "
                f"{self.anchor_tasks}"
            )
        if self.hard_tasks + self.anchor_tasks > self.screen_tasks:
            raise ValueError(
                f"hard_tasks + anchor_tasks ({self.hard_tasks} + {self.anchor_tasks}) exceed "
                f"the {self.screen_tasks} screened reaches; screen more or take fewer"
            )
        if self.rounds < 1 or self.epochs < 1 or self.batch_size < 1:
            raise ValueError("rounds, epochs and batch_size must be >= 1")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")

    def screened_seeds(self) -> list[int]:
        """The train reset seeds of the screening, in train order."""
        return split_seeds("train", self.first_task + self.screen_tasks)[self.first_task :]


@dataclass(frozen=True)
class RolloutUnit:
    """Rollouts of ``policy`` on ``seeds``, MPC-labelled when ``labelled``."""

    policy: ResidualReachPolicy
    seeds: tuple[int, ...]
    labelled: bool


def run_rollouts(unit: RolloutUnit) -> list[Rollout]:
    """The unit function: one :class:`~mybot.agents.fresh_dagger.Rollout` per seed.

    It runs torch on one thread: a rollout's forward passes are of one observation each, where
    more threads only contend with the other workers for the cores.
    """
    kwargs = unit.policy.record.env_kwargs
    env = residual_env(kwargs["residual_scale"], kwargs.get("joint_range_observation", False))
    expert = DDPExpert(TASK_FAMILY_ENV_ID, mode="mpc") if unit.labelled else None
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        return [learner_rollout(env, seed, unit.policy, expert) for seed in unit.seeds]
    finally:
        th.set_num_threads(threads)
        env.close()
        if expert is not None:
            expert.close()


def rollouts(
    policy: ResidualReachPolicy,
    seeds: list[int],
    labelled: bool,
    workers: int,
    description: str,
) -> list[Rollout]:
    """:func:`run_rollouts` of ``seeds`` in units of :data:`UNIT_TASKS`, on ``workers``
    processes, in the order of ``seeds``."""
    units = [
        RolloutUnit(policy, tuple(seeds[start : start + UNIT_TASKS]), labelled)
        for start in range(0, len(seeds), UNIT_TASKS)
    ]
    parts = map_units(run_rollouts, units, workers, description=description)
    return [rollout for part in parts for rollout in part]


def members(policy: ResidualReachPolicy) -> list[ResidualNetwork]:
    """The networks a fit changes: the ensemble's members, or the single network."""
    network = policy.network
    return list(network.members) if isinstance(network, ResidualEnsemble) else [network]


def hard_reach_dagger(
    prior_dir: Path | str,
    out: Path | str,
    config: HardReachDaggerConfig = HardReachDaggerConfig(),
    workers: int = 1,
) -> ResidualReachPolicy:
    """Continue the policy (single or ensemble) saved in ``prior_dir`` with DAgger on the
    reaches where it meets a joint range (module docstring); saves it in ``out`` after every
    round and returns the last round's policy.

    Raises ``ValueError`` for a directory that holds no residual policy (before any rollout),
    or when the policy meets no joint range on the screened reaches.
    """
    prior = load_residual_policy(prior_dir)
    generator, rng = training_randomness(config.seed)
    seeds = config.screened_seeds()
    screened = rollouts(prior, seeds, False, workers, "screening reaches")
    costs = np.array([rollout.joint_range_cost for rollout in screened])
    order = np.argsort(-costs, kind="stable")
    met = int(np.count_nonzero(costs > 0))
    if met == 0:
        raise ValueError(
            f"the policy met no joint range on the {len(seeds)} screened reaches; screen more "
            "(screen_tasks) or fine-tune it otherwise"
        )
    hard = [seeds[k] for k in order[: min(met, config.hard_tasks)]]
    others = order[len(hard) :]
    anchors = [screened[k] for k in rng.choice(others, config.anchor_tasks, replace=False)]
    anchor_states = np.concatenate([r.observations for r in anchors]) if anchors else None
    # an anchor state's label: each member's own residual there, before any fitting
    anchor_labels = [
        None if anchor_states is None else network_residuals(network, anchor_states)
        for network in members(prior)
    ]
    record = PolicyRecord(
        env_id=TASK_FAMILY_ENV_ID,
        env_kwargs=dict(prior.record.env_kwargs),
        hidden=list(prior.record.hidden),
        training=_training_record(prior_dir, prior, config, screened, costs, hard),
        versions=package_versions(),
        members=prior.record.members,
    )
    policy = ResidualReachPolicy(copy.deepcopy(prior.network), record)
    hard_states: list[np.ndarray] = []
    hard_labels: list[np.ndarray] = []
    for round_ in range(1, config.rounds + 1):
        visited = rollouts(policy, hard, True, workers, f"hard reaches, round {round_}")
        hard_states += [r.observations for r in visited]
        hard_labels += [r.labels for r in visited]
        states = _stack(hard_states, anchor_states)
        losses = [
            fit(
                network,
                states,
                _stack(hard_labels, anchor_labels[k]),
                config.epochs,
                config.learning_rate,
                config.batch_size,
                generator,
            )
            for k, network in enumerate(members(policy))
        ]
        record.training["rounds"].append(
            {
                "round": round_,
                "hard_joint_range_cost_before": float(
                    np.mean([r.joint_range_cost for r in visited])
                ),
                "hard_cost_before": float(np.mean([r.cost for r in visited])),
                "samples": int(sum(len(s) for s in hard_states)),
                "losses": losses,
            }
        )
        policy.save(out)
    return policy


def _training_record(
    prior_dir: Path | str,
    prior: ResidualReachPolicy,
    config: HardReachDaggerConfig,
    screened: list[Rollout],
    costs: np.ndarray,
    hard: list[int],
) -> dict[str, Any]:
    """The record's ``training``: the method, the prior, the screening (its rollouts and their
    joint-range ``costs``) and (for an ensemble) one entry per member, so that ``DIR:K`` names
    member K."""
    training: dict[str, Any] = {
        "method": METHOD,
        "prior": str(prior_dir),
        "prior_sha256": weights_digest(prior_dir),
        "prior_training": prior.record.training,
        "config": asdict(config),
        "screening": {
            "reaches": len(screened),
            "with_joint_range_cost": int(np.count_nonzero(costs > 0)),
            "mean_joint_range_cost": float(costs.mean()),
            "mean_cost": float(np.mean([rollout.cost for rollout in screened])),
        },
        "hard_seeds": hard,
        "rounds": [],
    }
    if prior.record.members > 1:
        training["members"] = [
            {
                "source": f"{prior_dir}:{k}",
                "sha256": training["prior_sha256"],
                "training": {"method": METHOD, "prior_training": member["training"]},
            }
            for k, member in enumerate(prior.record.training["members"])
        ]
    return training


def _stack(parts: list[np.ndarray], anchor: np.ndarray | None) -> np.ndarray:
    """The hard data's ``parts`` and the anchor's rows in one array."""
    return np.concatenate(parts if anchor is None else [*parts, anchor])
