"""Distilling the DDP expert into a :class:`~mybot.agents.residual_policy.ResidualReachPolicy`.

The learner acts on the reference-residual reach env (:mod:`mybot_env.envs.reference_residual`).
Its labels are the DDP closed-loop law of each training task, u_i(x) = U_i + K_i (x - X_i)
(the plan's controls U and states X), minus the reference's feedforward u*_i, at whatever state
x the arm is in. The gains K are those of the plan's final backward pass with a small
joint-space tracking weight added to l_xx (:func:`stabilized_gains`): eq. (7) weighs only the
hand's pose, so the DDP's own gains leave the redundant arm's self-motion unchecked, and a
learner that strays from the plan drifts by up to radians in joint space while the hand stays
within centimetres, into states where the linear law is no label at all. On the plan the law
is the plan itself, whatever K. Three ways of visiting states, one after the other:

1. **On the plan and around it (DART).** The expert's own law drives the arm, with white
   torque-rate noise of each of ``noise_levels`` (Nm/s) added to what is executed (Laskey et
   al., 2017): the learner sees states next to the plan, labelled with the expert's
   correction, so it learns the DDP's feedback and not only its nominal controls.
2. **DAgger** (Ross, Gordon and Bagnell, 2011): ``dagger_rounds`` rounds in which the learner
   acts (the expert with probability ``dagger_beta ** k`` in round k) and every visited state
   is labelled with the expert's law; the data set grows and the network is re-fitted.
3. The fit: the linear part's gain K is the mean of the DDP gains
   (:func:`~mybot.agents.residual_policy.mean_feedback_gain`), the MLP is fitted by mean
   squared error on the remainder, in units of its spread.

Plans of the training tasks are cached in ``OUT/plans/`` (one file per block of seeds,
written atomically), and the policy is saved after every round, so an interrupted run that is
started again with the same ``OUT`` plans nothing twice.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from tqdm.auto import tqdm

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.collection import package_versions
from mybot.agents.parallel import map_units
from mybot.agents.residual_policy import (
    PolicyRecord,
    ResidualNetwork,
    ResidualReachPolicy,
    mean_feedback_gain,
)
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID, split_seeds
from mybot.optimizers.backward_pass import backward_pass, expand
from mybot.planning.plan import plan
from mybot.planning.presets import preset_provider
from mybot.planning.problem import MyBotProblem
from mybot_env.envs.reference_residual import DEFAULT_RESIDUAL_SCALE
from mybot_env.registration import REACH_ENV_ID

PLAN_BLOCK = 50
"""Training tasks per cached plan file."""

JOINT_TRACKING_WEIGHT = 1e-3
"""Added to l_xx's joint-position block at every step (per rad^2) for :func:`stabilized_gains`;
a tenth of it on the joint velocities. Against the DDP's own gains it cut the joint drift of the
expert under 1-3 Nm/s torque-rate noise 3-7 fold and raised its noisy cost by about 1 %."""


@dataclass(frozen=True)
class ExpertPlan:
    """The converged DDP plan of one reach: X (N+1, 21), U (N, 7), K (N, 7, 21)."""

    seed: int
    states: np.ndarray
    controls: np.ndarray
    gains: np.ndarray
    cost: float
    status: str

    def torque_rate(self, step: int, state: np.ndarray) -> np.ndarray:
        """The closed-loop law U_i + K_i (x - X_i) at step i."""
        return self.controls[step] + self.gains[step] @ (state - self.states[step])


@dataclass(frozen=True)
class DistillationConfig:
    """Settings of :func:`distill` (defaults: the shipped policy's)."""

    tasks: int = 1000
    noise_levels: tuple[float, ...] = (0.0, 1.0, 3.0)
    dagger_rounds: int = 2
    dagger_beta: float = 0.5
    hidden: tuple[int, ...] = (256, 256)
    epochs: int = 25
    dagger_epochs: int = 8
    learning_rate: float = 1e-3
    dagger_learning_rate: float = 3e-4
    batch_size: int = 256
    residual_scale: float = DEFAULT_RESIDUAL_SCALE
    joint_range_observation: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        if self.tasks < 1 or self.dagger_rounds < 0 or self.epochs < 1:
            raise ValueError("tasks and epochs must be >= 1 and dagger_rounds >= 0")
        check_dart_settings("noise_levels", self.noise_levels, self.dagger_beta, allow_none=False)


def check_dart_settings(
    name: str, noise_levels: Sequence[float], dagger_beta: float, allow_none: bool
) -> None:
    """Raise ``ValueError`` unless ``noise_levels`` (the setting ``name``; empty only if
    ``allow_none``) are finite torque-rate noise levels >= 0 and ``dagger_beta`` lies in [0, 1)."""
    if (not noise_levels and not allow_none) or any(
        not np.isfinite(s) or s < 0 for s in noise_levels
    ):
        amount = "finite numbers" if allow_none else "one or more finite numbers"
        raise ValueError(f"{name} must be {amount} >= 0 (Nm/s), got {noise_levels!r}")
    if not 0.0 <= dagger_beta < 1.0:
        raise ValueError(f"dagger_beta must lie in [0, 1), got {dagger_beta}")


def training_randomness(seed: int) -> tuple[th.Generator, np.random.Generator]:
    """Seed torch for a fit from ``seed`` on one thread, and return the fit's batch generator and
    the rollouts' noise generator."""
    th.set_num_threads(1)  # small batches: more threads only contend with the env and planners
    th.manual_seed(seed)
    return th.Generator().manual_seed(seed), np.random.default_rng(seed)


def stabilized_gains(
    problem: MyBotProblem, states: np.ndarray, controls: np.ndarray, weight: float
) -> np.ndarray:
    """Feedback gains (N, 7, 21) of the backward pass along a plan, with ``weight`` I added to
    l_xx's joint-position block and ``weight / 10`` I to its joint-velocity block.

    Raises ``RuntimeError`` if the pass finds Q_uu not positive definite (it does not at a
    converged plan, whose Q_uu the weight does not touch).
    """
    n, nq = len(controls), problem.model.nq
    expansion = expand(problem.derivatives(states, controls, False), 2 * nq + problem.model.na,
                       problem.control_dim, n, False)  # fmt: skip
    expansion.lxx[:, :nq, :nq] += weight * np.eye(nq)
    expansion.lxx[:, nq : 2 * nq, nq : 2 * nq] += 0.1 * weight * np.eye(nq)
    backward = backward_pass(expansion, 1e-9, None, None)
    if backward is None:
        raise RuntimeError("the stabilized backward pass found Q_uu not positive definite")
    return backward.K


def plan_task(seed: int) -> ExpertPlan:
    """Plan the reach that ``MyBotArmReach-v1``'s ``reset(seed=seed)`` draws (default preset),
    with the :func:`stabilized_gains` of its plan."""
    env = gym.make(TASK_FAMILY_ENV_ID)
    try:
        env.reset(seed=seed)
        arm = env.unwrapped
        result = plan(task=arm.task, model=arm.model)
        problem = MyBotProblem(
            arm.model, arm.reference, provider=preset_provider(arm.model, "default")
        )
        gains = stabilized_gains(problem, result.X, result.U, JOINT_TRACKING_WEIGHT)
    finally:
        env.close()
    return ExpertPlan(
        seed, result.X, result.U, gains.astype(np.float32), result.cost, result.status.value
    )


def load_or_plan(seeds: Sequence[int], cache: Path, workers: int = 1) -> list[ExpertPlan]:
    """The plans of ``seeds``, from ``cache`` where a block is stored, else planned and stored.

    Each block file names the env its reaches were drawn from; a block of another env (or one
    written before blocks named it, when the family was ``MyBotArmReach-v0``) is refused with
    a ``ValueError``, never used for the task family's reaches.
    """
    cache.mkdir(parents=True, exist_ok=True)
    plans: list[ExpertPlan] = []
    blocks = [list(seeds[k : k + PLAN_BLOCK]) for k in range(0, len(seeds), PLAN_BLOCK)]
    for block in tqdm(blocks, desc="expert plans", unit="block"):
        path = cache / f"plans-{block[0]:06d}-{len(block)}.npz"
        if path.is_file():
            with np.load(path) as stored:
                env_id = str(stored["env_id"]) if "env_id" in stored else REACH_ENV_ID
                if env_id != TASK_FAMILY_ENV_ID:
                    raise ValueError(
                        f"{path} holds plans of {env_id}'s reaches, not of the task family "
                        f"{TASK_FAMILY_ENV_ID}'s: give another plan cache (--plans) or delete "
                        f"{cache}"
                    )
                plans += [
                    ExpertPlan(int(s), x, u, k, float(c), str(st))
                    for s, x, u, k, c, st in zip(
                        stored["seed"],
                        stored["X"],
                        stored["U"],
                        stored["K"],
                        stored["cost"],
                        stored["status"],
                        strict=True,
                    )
                ]
            continue
        new = map_units(plan_task, block, workers, progress=False)
        temporary = path.with_name(path.stem + ".tmp.npz")
        np.savez(
            temporary,
            env_id=TASK_FAMILY_ENV_ID,
            seed=[p.seed for p in new],
            X=[p.states for p in new],
            U=[p.controls for p in new],
            K=[p.gains for p in new],
            cost=[p.cost for p in new],
            status=[p.status for p in new],
        )
        os.replace(temporary, path)
        plans += new
    return plans


def rollout_samples(
    env: gym.Env,
    expert: ExpertPlan,
    rng: np.random.Generator,
    noise: float = 0.0,
    learner: ResidualReachPolicy | None = None,
    expert_share: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """One episode of ``expert``'s task on the residual env: observations and residual labels.

    Each step executes the expert's law (plus white noise of std ``noise`` Nm/s) with
    probability ``expert_share``, else ``learner``'s action; the label is always the expert's
    residual u_i(x) - u*_i at the visited state.
    """
    observation, _ = env.reset(seed=expert.seed)
    wrapper, arm = env.unwrapped_residual, env.unwrapped  # type: ignore[attr-defined]
    observations, labels = [], []
    for step in range(len(expert.controls)):
        label = expert.torque_rate(step, arm.state) - wrapper.reference_torque_rate()
        observations.append(observation)
        labels.append(label)
        if learner is None or rng.random() < expert_share:
            residual = label + noise * rng.standard_normal(label.shape)
        else:
            residual = learner.residual(observation[None])[0]
        action = residual / wrapper.residual_scale
        observation, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    return np.array(observations), np.array(labels)


def fit(
    network: ResidualNetwork,
    observations: np.ndarray,
    labels: np.ndarray,
    epochs: int,
    learning_rate: float,
    batch_size: int,
    generator: th.Generator,
) -> float:
    """Mean-squared-error epochs on the MLP's part of the labels; the final training loss."""
    inputs = th.as_tensor(observations, dtype=th.float32)
    targets = th.as_tensor(
        (labels - network.linear_part(observations)) / network.label_std.numpy(),
        dtype=th.float32,
    )
    optimizer = th.optim.Adam(network.mlp.parameters(), lr=learning_rate)
    network.train()
    for _ in tqdm(range(epochs), desc="fit", unit="epoch", leave=False):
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


def residual_env(residual_scale: float, joint_range_observation: bool = False) -> gym.Env:
    """The reach env with residual actions (and the joint-range distances observed with
    ``joint_range_observation``), its wrapper reachable as ``unwrapped_residual``."""
    env = gym.make(
        TASK_FAMILY_ENV_ID, **residual_env_kwargs(residual_scale, joint_range_observation)
    )
    wrapper = env
    while not hasattr(wrapper, "reference_torque_rate"):
        wrapper = wrapper.env
    env.unwrapped_residual = wrapper  # type: ignore[attr-defined]
    return env


def residual_env_kwargs(residual_scale: float, joint_range_observation: bool) -> dict[str, Any]:
    """``gym.make`` keywords of the env a policy is distilled on (the joint-range keyword only
    where it is set, so the records of policies without it stay as they were)."""
    kwargs: dict[str, Any] = {"reference_residual": True, "residual_scale": residual_scale}
    if joint_range_observation:
        kwargs["joint_range_observation"] = True
    return kwargs


def distill(
    config: DistillationConfig,
    out: Path | str,
    workers: int = 1,
    plan_cache: Path | str | None = None,
) -> ResidualReachPolicy:
    """Plan ``config.tasks`` training reaches, fit the policy (module docstring), save it in OUT.

    Plans are cached in ``plan_cache`` (default ``OUT/plans``; runs may share one). Returns the
    policy of the last round; ``OUT/policy.json`` records the config, each round's data size
    and loss.
    """
    out = Path(out)
    plan_cache = out / "plans" if plan_cache is None else Path(plan_cache)
    generator, rng = training_randomness(config.seed)
    experts = load_or_plan(split_seeds("train", config.tasks), plan_cache, workers)
    env = residual_env(config.residual_scale, config.joint_range_observation)
    record = PolicyRecord(
        env_id=TASK_FAMILY_ENV_ID,
        env_kwargs=residual_env_kwargs(config.residual_scale, config.joint_range_observation),
        hidden=list(config.hidden),
        training={"config": asdict(config), "rounds": []},
        versions=package_versions(),
    )
    network = ResidualNetwork(config.hidden, record.observation_dim)
    samples = [
        rollout_samples(env, expert, rng, noise)
        for expert in tqdm(experts, desc="expert rollouts", unit="task")
        for noise in config.noise_levels
    ]
    observations = np.concatenate([o for o, _ in samples])
    labels = np.concatenate([y for _, y in samples])
    network.set_statistics(mean_feedback_gain([e.gains for e in experts]), observations, labels)
    loss = fit(
        network,
        observations,
        labels,
        config.epochs,
        config.learning_rate,
        config.batch_size,
        generator,
    )
    policy = ResidualReachPolicy(network, record)
    record.training["rounds"].append({"round": 0, "samples": len(labels), "loss": loss})
    policy.save(out)
    for round_ in range(1, config.dagger_rounds + 1):
        share = config.dagger_beta**round_
        new = [
            rollout_samples(env, expert, rng, learner=policy, expert_share=share)
            for expert in tqdm(experts, desc=f"DAgger round {round_}", unit="task")
        ]
        observations = np.concatenate([observations, *(o for o, _ in new)])
        labels = np.concatenate([labels, *(y for _, y in new)])
        loss = fit(
            network,
            observations,
            labels,
            config.dagger_epochs,
            config.dagger_learning_rate,
            config.batch_size,
            generator,
        )
        record.training["rounds"].append({"round": round_, "samples": len(labels), "loss": loss})
        policy.save(out)
    env.close()
    return policy
