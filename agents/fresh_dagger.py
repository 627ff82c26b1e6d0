"""DAgger on reaches a distilled policy has not seen, labelled by the DDP-MPC expert.

A policy from :func:`~mybot.agents.distillation.distill` fits its own training reaches closely,
but on a new reach it drifts along the arm's self-motion, which eq. (7) does not weigh, until a
joint meets its joint-range barrier. The states of that drift never enter its data: its DAgger
rounds roll it out on its training reaches, where it does not drift. And the plan's law
U_i + K_i (x - X_i) is no label for a state radians away from X_i.

:func:`fresh_dagger` continues from such a prior and shows it those states:

1. Its data again, on its own training reaches and labelled by their plans' law: DART rollouts at
   its noise levels, and one DAgger round of the prior (the expert acting with probability
   ``dagger_beta`` at each step).
2. ``rounds`` rounds, each on the next ``fresh_tasks / rounds`` train reaches after the prior's.
   Each round adds DART rollouts of these reaches' plans (at ``fresh_noise_levels``) and rollouts
   of the current policy alone. Every state the policy visits is labelled with the action of the
   DDP-MPC expert (:class:`~mybot.agents.expert.DDPExpert`, ``mode="mpc"``), which re-plans the
   rest of the reach from the policy's own state every 10 steps. A drifted state thus gets the
   optimal correction from where the arm is, not an extrapolation of a plan it has left.
3. After each round, the MLP is fitted again on all the data (``epochs`` at ``learning_rate``) and
   the policy is saved. Its gain and normalization stay the prior's.

The result is a :class:`~mybot.agents.residual_policy.ResidualReachPolicy` in the same format, on
the prior's env. Its record keeps the prior's digest and training record. The policy is saved
after every round; a run started again with the same ``OUT`` and plan cache plans nothing twice,
but collects its data again.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from mybot.agents.collection import package_versions
from mybot.agents.distillation import (
    check_dart_settings,
    fit,
    load_or_plan,
    residual_env,
    rollout_samples,
    training_randomness,
)
from mybot.agents.expert import DDPExpert
from mybot.agents.residual_policy import (
    PolicyRecord,
    ResidualReachPolicy,
    named_policy,
)
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID, split_seeds
from mybot_env.envs.arguments import OBSERVATION_DIM

METHOD = "DAgger on fresh reaches with MPC labels"


@dataclass(frozen=True)
class FreshDaggerConfig:
    """Settings of :func:`fresh_dagger` (module docstring)."""

    fresh_tasks: int = 500
    rounds: int = 2
    fresh_noise_levels: tuple[float, ...] = (0.0, 1.0)
    dagger_beta: float = 0.5
    epochs: int = 8
    learning_rate: float = 3e-4
    batch_size: int = 256
    seed: int = 0

    def __post_init__(self) -> None:
        if self.rounds < 1 or self.fresh_tasks < self.rounds:
            raise ValueError(
                f"rounds must be >= 1 and fresh_tasks >= rounds (each round needs a reach), got "
                f"rounds={self.rounds}, fresh_tasks={self.fresh_tasks}"
            )
        if self.epochs < 1 or self.batch_size < 1 or not self.learning_rate > 0:
            raise ValueError("epochs and batch_size must be >= 1 and learning_rate > 0")
        check_dart_settings(
            "fresh_noise_levels", self.fresh_noise_levels, self.dagger_beta, allow_none=True
        )


@dataclass(frozen=True)
class Rollout:
    """One episode of a learner on the residual env: the observations it visited, the DDP-MPC
    expert's residual labels there (None for an unlabelled rollout), and its J and the
    joint-range term of J (eq. 7, as the env's rewards sum them)."""

    seed: int
    observations: np.ndarray
    labels: np.ndarray | None
    cost: float
    joint_range_cost: float


def learner_rollout(
    env: gym.Env,
    seed: int,
    learner: ResidualReachPolicy,
    expert: DDPExpert | None = None,
) -> Rollout:
    """One episode of reach ``seed`` driven by ``learner`` on the residual env
    (:func:`~mybot.agents.distillation.residual_env`), each observation labelled, when an MPC
    ``expert`` is given, with the residual it would apply there: u_MPC(x_i) - u*_i."""
    observation, _ = env.reset(seed=seed)
    wrapper = env.unwrapped_residual  # type: ignore[attr-defined]
    observations, labels = [], []
    cost = joint_range_cost = 0.0
    episode_start = True
    while True:
        if expert is not None:
            action, _ = expert.predict(
                observation[:OBSERVATION_DIM], episode_start=np.array([episode_start])
            )
            episode_start = False
            labels.append(action * expert.action_scale - wrapper.reference_torque_rate())
        observations.append(observation)
        residual = learner.residual(observation[None])[0]
        observation, reward, terminated, truncated, info = env.step(
            residual / wrapper.residual_scale
        )
        cost -= float(reward)
        joint_range_cost -= float(info["reward_joint_range"])
        if terminated or truncated:
            return Rollout(
                seed=seed,
                observations=np.array(observations),
                labels=np.array(labels) if expert is not None else None,
                cost=cost,
                joint_range_cost=joint_range_cost,
            )


def distilled_prior(prior: Path | str) -> tuple[ResidualReachPolicy, str]:
    """The single distilled policy that ``prior`` names (a directory, or ``DIR:K`` for member K
    of an ensemble) and the SHA-256 of its weights.

    Raises ``ValueError`` for an ensemble named without ``:K`` or for a policy that ``mybot
    distill`` did not write (its record must name its training reaches and noise levels).
    """
    policy, source = named_policy(str(prior))
    config = policy.record.training.get("config", {})
    if "tasks" not in config or "noise_levels" not in config:
        raise ValueError(
            f"{prior} was not written by `mybot distill` (its record names no training "
            f"reaches; its method is {policy.record.training.get('method', 'unknown')!r}); give a "
            "distilled policy"
        )
    return policy, source.get("member_sha256", source["sha256"])


def fresh_dagger(
    prior_dir: Path | str,
    out: Path | str,
    config: FreshDaggerConfig = FreshDaggerConfig(),
    plan_cache: Path | str | None = None,
    workers: int = 1,
) -> ResidualReachPolicy:
    """Continue the distilled policy that ``prior_dir`` names (a directory or ``DIR:K``, see
    :func:`distilled_prior`) with DAgger on fresh reaches (module docstring) and save it in
    ``out`` after every round; returns the last round's policy.

    Plans of the prior's training reaches and of the fresh ones are cached in ``plan_cache``
    (default ``OUT/plans``; the prior's own cache can be shared).
    """
    policy, prior_sha256 = distilled_prior(prior_dir)
    prior_training = policy.record.training
    tasks = int(prior_training["config"]["tasks"])
    out = Path(out)
    plan_cache = out / "plans" if plan_cache is None else Path(plan_cache)
    generator, rng = training_randomness(config.seed)
    plans = load_or_plan(split_seeds("train", tasks + config.fresh_tasks), plan_cache, workers)
    trained, fresh = plans[:tasks], plans[tasks:]
    kwargs = policy.record.env_kwargs
    env = residual_env(kwargs["residual_scale"], kwargs.get("joint_range_observation", False))
    expert = DDPExpert(TASK_FAMILY_ENV_ID, mode="mpc")
    record = PolicyRecord(
        env_id=TASK_FAMILY_ENV_ID,
        env_kwargs=dict(kwargs),
        hidden=list(policy.record.hidden),
        training={
            "method": METHOD,
            "prior": str(prior_dir),
            "prior_sha256": prior_sha256,
            "prior_training": prior_training,
            "config": asdict(config),
            "rounds": [],
        },
        versions=package_versions(),
    )
    policy = ResidualReachPolicy(policy.network, record)
    try:
        samples = [
            rollout_samples(env, plan, rng, noise)
            for plan in tqdm(trained, desc="training reaches, DART", unit="task")
            for noise in prior_training["config"]["noise_levels"]
        ]
        samples += [
            rollout_samples(env, plan, rng, learner=policy, expert_share=config.dagger_beta)
            for plan in tqdm(trained, desc="training reaches, DAgger", unit="task")
        ]
        observations = np.concatenate([o for o, _ in samples])
        labels = np.concatenate([y for _, y in samples])
        for round_, block in enumerate(np.array_split(np.arange(len(fresh)), config.rounds)):
            new = [
                rollout_samples(env, fresh[k], rng, noise)
                for k in block
                for noise in config.fresh_noise_levels
            ]
            for k in tqdm(block, desc=f"fresh reaches, round {round_ + 1}", unit="task"):
                rollout = learner_rollout(env, fresh[k].seed, policy, expert)
                new.append((rollout.observations, rollout.labels))
            observations = np.concatenate([observations, *(o for o, _ in new)])
            labels = np.concatenate([labels, *(y for _, y in new)])
            loss = fit(
                policy.network, observations, labels, config.epochs, config.learning_rate,
                config.batch_size, generator,
            )  # fmt: skip
            record.training["rounds"].append(
                {
                    "round": round_ + 1,
                    "fresh_seeds": [int(fresh[block[0]].seed), int(fresh[block[-1]].seed)],
                    "samples": len(labels),
                    "loss": loss,
                }
            )
            policy.save(out)
    finally:
        expert.close()
        env.close()
    return policy
