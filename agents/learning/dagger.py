"""The DAgger loop (Ross, Gordon and Bagnell, 2011), once, with its schedule as settings.

:func:`dagger` runs a list of :class:`Round` on a network. Each round

1. **collects**: on each of its reaches, one :func:`~mybot.agents.learning.rollout.rollout`
   per :class:`Collect`: the expert alone (``beta`` 1), with white torque-rate noise of
   ``noise`` Nm/s on what it executes (DART, Laskey et al., 2017: states next to the plan,
   labelled with the expert's correction); the learner alone (``beta`` 0); or a mix, the expert
   acting with probability ``beta`` at each step. Every visited state is labelled by the
   collect's labeler (:mod:`mybot.agents.learning.labelers`): the plan's closed-loop law, or
   the DDP-MPC expert re-planned from the learner's own state. Reaches go to the backend in
   units of :data:`UNIT_REACHES`.
2. **stores** the round's samples (:class:`~mybot.agents.learning.dataset.DatasetStore`), the
   labels before the workspace's ``label_from_phase`` set to 0;
3. **fits** every member of the network (:func:`~mybot.agents.learning.learner.fit`) on the
   ``earlier`` samples (data of earlier stages, which anchor the fit to what was learned), the
   samples of the rounds so far (DAgger's aggregation) and the ``anchors``: states with each
   member's own label there before the stage, which keep a member where it was already near
   the optimum (the role of the prior term in TD3+BC). A round marked ``statistics`` first
   fixes the network's gain and normalization from its data; later fits move the MLP alone.
4. **stores** the weights and the round's record (samples, losses, and the learner's mean J
   and joint-range term of J on its own rollouts, before the fit).

A stored round is read back instead of being run again, so an interrupted run resumes at the
first unfinished round with identical results. The schedules of the methods are settings of
this loop: :func:`distill_rounds` (DART, then DAgger rounds with plan labels),
:func:`fresh_rounds` (DAgger on fresh reaches with MPC labels) and :func:`hard_rounds`
(DAgger with MPC labels on the reaches where the policy met a joint range,
:func:`screen` and :func:`anchor_samples` pick them and the anchors).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.learning.dataset import DatasetStore, Samples, aggregate
from mybot.agents.learning.labelers import ExpertPlan, MPCLabeler, PlanLabeler
from mybot.agents.learning.learner import (
    NetworkPolicy,
    fit,
    members,
    randomness,
    set_statistics,
)
from mybot.agents.learning.policy import ResidualEnsemble, ResidualNetwork, network_residuals
from mybot.agents.learning.rollout import Labeler, rollout
from mybot.agents.parallel import Backend, map_units
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID
from mybot_env.envs.arguments import OBSERVATION_LAYOUT

UNIT_REACHES = 10
"""Reaches per parallel unit of a collection."""

LABELERS = ("plan", "mpc")


@dataclass(frozen=True)
class Collect:
    """One rollout on each reach of a round: the expert acts with probability ``beta`` (1: the
    expert alone, 0: the learner alone) with ``noise`` Nm/s of torque-rate noise, and
    ``labeler`` (``"plan"``, ``"mpc"``, or None for no labels: the learner alone) labels it."""

    labeler: str | None
    beta: float = 1.0
    noise: float = 0.0

    def __post_init__(self) -> None:
        if self.labeler is not None and self.labeler not in LABELERS:
            raise ValueError(f"labeler must be one of {LABELERS} or None, got {self.labeler!r}")
        if self.labeler is None and (self.beta != 0.0 or self.noise != 0.0):
            raise ValueError("without a labeler the learner acts alone: beta and noise must be 0")
        if not 0.0 <= self.beta <= 1.0 or not (np.isfinite(self.noise) and self.noise >= 0):
            raise ValueError(
                f"beta must lie in [0, 1] and noise be >= 0 (Nm/s), got {self.beta}, {self.noise}"
            )


@dataclass(frozen=True)
class Round:
    """One DAgger round: its ``collect`` on each of ``seeds``, then ``epochs`` of fitting at
    ``learning_rate``; ``name`` names its files."""

    name: str
    seeds: tuple[int, ...]
    collect: tuple[Collect, ...]
    epochs: int
    learning_rate: float
    batch_size: int = 256
    statistics: bool = False


@dataclass(frozen=True)
class Workspace:
    """Where and how a network's rounds run: ``directory`` keeps their files; ``seed`` and a
    round's place (its stream) seed everything it draws. A collected label at a phase i/N
    below ``label_from_phase`` is stored as 0 (the reference's own action there, the expert's
    residual from that phase on); a statistics round fixes the network's gain with or without
    ``feedback`` and keeps its MLP to the observation entries ``seen`` (None: all;
    :func:`~mybot.agents.learning.learner.set_statistics`)."""

    directory: Path
    env_kwargs: dict[str, Any]
    plans: Mapping[int, ExpertPlan]
    seed: int
    backend: Backend | int = 1
    progress: bool = True
    label_from_phase: float = 0.0
    feedback: bool = True
    seen: tuple[bool, ...] | None = None


@dataclass(frozen=True)
class Visit:
    """One rollout of a collection: the observations it visited, their labels (None without a
    labeler), and its J and joint-range term of J."""

    seed: int
    collect: int
    observations: np.ndarray
    labels: np.ndarray | None
    cost: float
    joint_range_cost: float


@dataclass(frozen=True)
class CollectUnit:
    """Rollouts of ``collect`` on ``seeds``: one parallel unit."""

    env_kwargs: dict[str, Any]
    policy: NetworkPolicy | None
    plans: tuple[ExpertPlan, ...]
    seeds: tuple[int, ...]
    collect: tuple[Collect, ...]
    stream: tuple[int, ...]


def collect_unit(unit: CollectUnit) -> list[Visit]:
    """The unit function: the unit's rollouts, reach by reach, each drawing from its own
    generator of ``(*stream, seed, collect index)``."""
    env = gym.make(TASK_FAMILY_ENV_ID, **unit.env_kwargs)
    labelers: dict[str, Labeler] = {}
    if any(c.labeler == "plan" for c in unit.collect):
        labelers["plan"] = PlanLabeler({plan.seed: plan for plan in unit.plans})
    if any(c.labeler == "mpc" for c in unit.collect):
        labelers["mpc"] = MPCLabeler()
    visits = []
    try:
        for seed in unit.seeds:
            for index, collect in enumerate(unit.collect):
                _, rng = randomness(*unit.stream, seed, index)
                played = rollout(
                    env,
                    seed,
                    unit.policy if collect.beta < 1.0 else None,
                    None if collect.labeler is None else labelers[collect.labeler],
                    beta=collect.beta,
                    noise=collect.noise,
                    rng=rng,
                )
                visits.append(
                    Visit(
                        seed=seed,
                        collect=index,
                        observations=played.visited,
                        labels=played.labels,
                        cost=played.cost,
                        joint_range_cost=played.cost_terms["joint_range"],
                    )
                )
    finally:
        env.close()
        for labeler in labelers.values():
            labeler.close()
    return visits


def collect(
    network: ResidualNetwork | ResidualEnsemble | None,
    seeds: Sequence[int],
    collects: Sequence[Collect],
    stream: tuple[int, ...],
    workspace: Workspace,
    description: str,
) -> list[Visit]:
    """Every rollout of ``collects`` on ``seeds`` (reach-major order), in units of
    :data:`UNIT_REACHES` on the workspace's backend.

    Raises ``ValueError`` if the learner is to act but there is no network."""
    learner = any(c.beta < 1.0 for c in collects)
    if learner and network is None:
        raise ValueError("a collect where the learner acts (beta < 1) needs a fitted network")
    policy = (
        NetworkPolicy(network, float(workspace.env_kwargs["residual_scale"])) if learner else None
    )
    planned = any(c.labeler == "plan" for c in collects)
    units = [
        CollectUnit(
            env_kwargs=workspace.env_kwargs,
            policy=policy,
            plans=tuple(workspace.plans[s] for s in chunk) if planned else (),
            seeds=tuple(chunk),
            collect=tuple(collects),
            stream=(workspace.seed, *stream),
        )
        for chunk in (seeds[k : k + UNIT_REACHES] for k in range(0, len(seeds), UNIT_REACHES))
    ]
    parts = map_units(
        collect_unit, units, workspace.backend, workspace.progress, f"{description} rollouts"
    )
    return [visit for part in parts for visit in part]


def dagger(
    network: ResidualNetwork | ResidualEnsemble,
    rounds: Sequence[Round],
    workspace: Workspace,
    stream: tuple[int, ...],
    earlier: Samples | None = None,
    anchors: Samples | None = None,
) -> list[dict[str, Any]]:
    """Run ``rounds`` on ``network`` in place (module docstring) and return their records.

    ``stream`` tells this call's rounds from the run's others (its rounds draw from
    ``(workspace.seed, *stream, round index, ...)``); ``anchors`` holds one label set per
    member (members, n, 7).

    Raises ``ValueError`` for anchors whose label sets do not match the members, or a
    ``statistics`` round on an ensemble.
    """
    nets = members(network)
    if anchors is not None and anchors.labels.shape[0] != len(nets):
        raise ValueError(
            f"the anchors hold {anchors.labels.shape[0]} label sets for {len(nets)} members"
        )
    store = DatasetStore(workspace.directory)
    own: list[Samples] = []
    records = []
    for index, round_ in enumerate(rounds):
        weights = workspace.directory / f"{round_.name}.pt"
        if round_.name not in store:
            visits = collect(
                network, round_.seeds, round_.collect, (*stream, index), workspace, round_.name
            )
            learner = [v for v in visits if round_.collect[v.collect].beta == 0.0]
            summary = {
                "reaches": [int(round_.seeds[0]), int(round_.seeds[-1])],
                "learner_cost": _mean([v.cost for v in learner]),
                "learner_joint_range_cost": _mean([v.joint_range_cost for v in learner]),
            }
            samples = aggregate([Samples(v.observations, v.labels) for v in visits])
            store.write(round_.name, _from_phase(samples, workspace.label_from_phase), summary)
        own.append(store.read(round_.name))
        if weights.is_file():
            stored = th.load(weights, weights_only=True)
            network.load_state_dict(stored["state"])
            records.append(stored["record"])
            continue
        if round_.statistics:
            if len(nets) != 1:
                raise ValueError("a statistics round fixes one network's gain, not an ensemble's")
            seen = None if workspace.seen is None else np.asarray(workspace.seen)
            plans = [workspace.plans[s] for s in round_.seeds]
            set_statistics(network, plans, own[-1], workspace.feedback, seen)
        data = aggregate([part for part in (earlier, *own) if part is not None])
        losses = []
        for k, member in enumerate(nets):
            generator, _ = randomness(workspace.seed, *stream, index, k)
            if anchors is not None:
                member_data = aggregate([data, Samples(anchors.observations, anchors.labels[k])])
            else:
                member_data = data
            losses.append(
                fit(
                    member,
                    member_data,
                    round_.epochs,
                    round_.learning_rate,
                    round_.batch_size,
                    generator,
                    workspace.progress,
                )
            )
        record = {
            "round": round_.name,
            **store.summary(round_.name),
            "samples": len(data) + (0 if anchors is None else len(anchors)),
            "losses": losses,
        }
        _save(weights, {"state": network.state_dict(), "record": record})
        records.append(record)
    return records


def distill_rounds(
    seeds: Sequence[int],
    noise: Sequence[float],
    epochs: int,
    learning_rate: float,
    dagger_rounds: int,
    dagger_beta: float,
    dagger_epochs: int,
    dagger_learning_rate: float,
    batch_size: int,
) -> list[Round]:
    """Distillation: round 0 rolls the plans' law out with each DART ``noise`` level and fixes
    the network's statistics; DAgger round k mixes the learner in (the expert acts with
    probability ``dagger_beta ** k``); plan labels throughout, all on ``seeds``."""
    seeds = tuple(seeds)
    first = Round(
        "distill-0",
        seeds,
        tuple(Collect("plan", 1.0, level) for level in noise),
        epochs,
        learning_rate,
        batch_size,
        statistics=True,
    )
    return [first] + [
        Round(
            f"distill-{k}",
            seeds,
            (Collect("plan", dagger_beta**k),),
            dagger_epochs,
            dagger_learning_rate,
            batch_size,
        )  # fmt: skip
        for k in range(1, dagger_rounds + 1)
    ]


def fresh_rounds(
    seeds: Sequence[int],
    rounds: int,
    noise: Sequence[float],
    epochs: int,
    learning_rate: float,
    batch_size: int,
) -> list[Round]:
    """DAgger on fresh reaches: ``seeds`` split into ``rounds`` consecutive blocks; each round
    rolls its block's plans out with each DART ``noise`` level (plan labels) and the learner
    alone, labelled by the DDP-MPC expert at its own states."""
    collects = (*(Collect("plan", 1.0, level) for level in noise), Collect("mpc", 0.0))
    return [
        Round(
            f"fresh-{k + 1}",
            tuple(int(s) for s in block),
            collects,
            epochs,
            learning_rate,
            batch_size,
        )  # fmt: skip
        for k, block in enumerate(np.array_split(np.asarray(seeds), rounds))
    ]


def hard_rounds(
    seeds: Sequence[int], rounds: int, epochs: int, learning_rate: float, batch_size: int
) -> list[Round]:
    """DAgger on the hard reaches ``seeds``: the learner alone, MPC labels, ``rounds`` times."""
    return [
        Round(
            f"hard-{k}", tuple(seeds), (Collect("mpc", 0.0),), epochs, learning_rate, batch_size
        )  # fmt: skip
        for k in range(1, rounds + 1)
    ]


def screen(
    network: ResidualNetwork | ResidualEnsemble,
    seeds: Sequence[int],
    workspace: Workspace,
    stream: tuple[int, ...],
) -> list[Visit]:
    """The network's own unlabelled rollouts on ``seeds``: their joint-range terms of J tell
    the hard reaches (:func:`~mybot.agents.learning.tasks.hard_reaches`)."""
    return collect(network, seeds, (Collect(None, 0.0),), stream, workspace, "screening")


def anchor_samples(
    network: ResidualNetwork | ResidualEnsemble, visits: Sequence[Visit], anchors: Sequence[int]
) -> Samples:
    """The states the screening visited on the ``anchors`` reaches, labelled by each member's
    own residual there (members, n, 7)."""
    chosen = set(anchors)
    observations = np.concatenate([v.observations for v in visits if v.seed in chosen])
    labels = np.stack([network_residuals(member, observations) for member in members(network)])
    return Samples(observations, labels)


def _from_phase(samples: Samples, phase: float) -> Samples:
    """``samples`` with the labels of observations at a phase below ``phase`` set to 0."""
    if phase == 0.0:
        return samples
    before = samples.observations[:, OBSERVATION_LAYOUT["phase"]] < phase
    return Samples(samples.observations, np.where(before, 0.0, samples.labels))


def _mean(values: Sequence[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _save(path: Path, content: dict[str, Any]) -> None:
    """``th.save`` to ``path`` atomically."""
    temporary = path.with_name(f".{path.name}.tmp")
    th.save(content, temporary)
    os.replace(temporary, path)
