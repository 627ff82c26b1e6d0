"""Training runs: :func:`train` from a :class:`TrainingConfig`, :func:`resume_training` of an
interrupted (or finished) one.

A run builds the env (``n_envs`` copies, VecNormalize when asked) and the agent from its
hyperparameters (:mod:`.hyperparameters`), applies the warm start (:mod:`.warm_start`), records
the cost of the warm-started agent, then trains with the callbacks of :mod:`.callbacks`, writing
what :mod:`.artifacts` lays out.

A run may start from a policy directory instead (``init``, ``mybot train --algo ppo --init
DIR``): the agent takes that policy's class, architecture and weights (a residual network
included, :class:`mybot.agents.learning.policy.ResidualPolicy`), acts in its env with its
keywords and continues with PPO and the hyperparameters' settings; ``log_std_init`` of the
hyperparameters' ``policy_kwargs``, when given, resets the exploration std, and their other
policy keywords are not used.

Checkpoints and interruption
----------------------------
The checkpoint is rewritten (atomically, as a whole directory) after the warm start, every
``checkpoint_freq`` agent steps, at the end, and when a KeyboardInterrupt (Ctrl-C) stops
training; :func:`resume_training` then reloads the model, its VecNormalize statistics and the
replay buffer and trains with ``reset_num_timesteps=False`` to the same total target. As in
SB3, an unfinished episode (and, for PPO, a partly collected rollout) is dropped at the
interruption (the transition of the interrupted step itself is counted in ``num_timesteps``
but not stored), and the random generators are re-seeded with ``seed + num_timesteps``, so a
resumed run is reproducible but not identical to an uninterrupted one.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

import mybot_env  # noqa: F401  (registers the env ids)
from mybot.agents.algorithms import algorithm_class
from mybot.agents.behaviour_cloning import BehaviourCloningConfig, BehaviourCloningResult
from mybot.agents.evaluation import evaluate_policy_cost
from mybot.agents.replay_seeding import SeedingResult
from mybot.agents.training.artifacts import (
    CHECKPOINT_DIR,
    EVALUATION_DIR,
    MODEL_FILE,
    REPLAY_BUFFER_FILE,
    RUN_FILE,
    TENSORBOARD_DIR,
    VECNORMALIZE_FILE,
    RunRecord,
    built_by,
    latest_checkpoint,
    portable,
    save_checkpoint,
)
from mybot.agents.training.callbacks import (
    CriticWarmup,
    PeriodicCheckpoint,
    TqdmProgress,
    evaluation_callback,
)
from mybot.agents.training.hyperparameters import (
    NOISE_TYPES,
    Hyperparameters,
    canonical_env_id,
    validate_hyperparameters,
)
from mybot.agents.training.loading import TrainedAgent, load_trained
from mybot.agents.training.warm_start import (
    apply_warm_start,
    check_warm_start,
    load_compatible_demonstrations,
)

EVALUATION_SEED_OFFSET = 10_000
"""Evaluation episodes use reset seeds ``seed + 10_000, ...``, apart from the training's."""


@dataclass(frozen=True)
class TrainingConfig:
    """One training run.

    Parameters
    ----------
    algo : {"ppo", "sac", "td3"}
    env_id : str
        A registered id, bare (``"MyBotArm-v0"``) or with its module
        (``"mybot_env:MyBotArm-v0"``).
    out : Path
        Output directory (:mod:`.artifacts`); must not hold a run already.
    hyperparameters : mapping
        One env's flat entry (:func:`load_hyperparameters`); SB3's defaults where empty.
    total_timesteps : int, optional
        Agent steps to train for; the entry's ``n_timesteps`` when None.
    seed : int
    warm_start : {"none", "bc", "demos", "bc+demos"}
    demos : Path, optional
        Demonstration directory (:mod:`mybot.agents.demonstrations`), needed by every warm
        start but "none".
    dagger_iterations : int, optional
        Overrides the entry's ``behaviour_cloning.dagger_iterations``.
    checkpoint_freq : int
        Agent steps between checkpoints (0: only after the warm start, at the end and on
        interruption).
    eval_freq : int
        Agent steps between deterministic evaluations logged to TensorBoard (0: none).
    eval_episodes : int
        Episodes per evaluation, and for the costs recorded after the warm start and at the end.
    progress : bool
        Show a tqdm progress bar.
    config_file : Path, optional
        Where the hyperparameters came from, recorded in run.json.
    init : Path, optional
        A PPO policy directory to start from (module docstring); ``env_id`` must be its env.
    """

    algo: str
    env_id: str
    out: Path
    hyperparameters: Mapping[str, Any] = field(default_factory=dict)
    total_timesteps: int | None = None
    seed: int = 0
    warm_start: str = "none"
    demos: Path | None = None
    dagger_iterations: int | None = None
    checkpoint_freq: int = 10_000
    eval_freq: int = 5_000
    eval_episodes: int = 5
    progress: bool = True
    config_file: Path | None = None
    init: Path | None = None


@dataclass
class TrainingResult:
    """The outcome of :func:`train` or :func:`resume_training`.

    Attributes
    ----------
    model : BaseAlgorithm
        The agent, in memory.
    vec_normalize : VecNormalize or None
        Its normalization wrapper (the training env) when normalize is on.
    out : Path
    num_timesteps, total_timesteps : int
        Steps done and the target.
    interrupted : bool
        True if a KeyboardInterrupt stopped training (a checkpoint was saved).
    behaviour_cloning : BehaviourCloningResult or None
    seeding : SeedingResult or None
    costs : dict of str to float
        Mean deterministic episode J: ``"warm_start"`` (after the warm start, before RL) and
        ``"final"`` (at the end of a finished run).
    """

    model: BaseAlgorithm
    vec_normalize: VecNormalize | None
    out: Path
    num_timesteps: int
    total_timesteps: int
    interrupted: bool
    behaviour_cloning: BehaviourCloningResult | None = None
    seeding: SeedingResult | None = None
    costs: dict[str, float] = field(default_factory=dict)


def train(config: TrainingConfig, callbacks: Sequence[BaseCallback] = ()) -> TrainingResult:
    """Train an agent from scratch or from a warm start.

    ``callbacks`` are SB3 callbacks added to the training's own.

    Raises
    ------
    ValueError
        For an unknown algorithm or warm start, invalid hyperparameters, a missing target
        (no ``total_timesteps`` nor ``n_timesteps``), a warm start without demonstrations (or
        demonstrations without a warm start), replay seeding with PPO, demonstrations of
        another env, an ``out`` that already holds a run, or an ``init`` that is not a PPO
        policy directory of ``env_id`` (or comes with a warm start or another algorithm).
    """
    start = time.perf_counter()
    source = str(config.config_file or "hyperparameters")
    hyper = validate_hyperparameters(config.algo, config.hyperparameters, source)
    check_warm_start(config.warm_start, config.algo, config.demos)
    total = config.total_timesteps or hyper.n_timesteps
    if not (isinstance(total, int) and total >= 1):
        raise ValueError(
            f"the number of timesteps must be a positive integer: pass total_timesteps "
            f"(--timesteps) or set n_timesteps in {source}; got {total!r}"
        )
    for name in ("checkpoint_freq", "eval_freq"):
        if not (isinstance(getattr(config, name), int) and getattr(config, name) >= 0):
            raise ValueError(f"{name} must be an integer >= 0, got {getattr(config, name)!r}")
    if not (isinstance(config.eval_episodes, int) and config.eval_episodes >= 1):
        raise ValueError(f"eval_episodes must be a positive integer, got {config.eval_episodes!r}")
    bc_config = BehaviourCloningConfig(**hyper.behaviour_cloning, seed=config.seed)
    if config.dagger_iterations is not None:
        bc_config = replace(bc_config, dagger_iterations=config.dagger_iterations)
    out = Path(config.out)
    if (out / RUN_FILE).exists():
        raise ValueError(
            f"{out} already holds a run ({RUN_FILE}): continue it with --resume or choose "
            "another --out"
        )
    init = None
    if config.init is not None:
        init = _load_init(config)
        hyper = replace(hyper, env_kwargs=dict(init.run.env_kwargs))
    demos = None
    if config.demos is not None:
        demos = load_compatible_demonstrations(config.demos, config.env_id, hyper.env_kwargs)

    out.mkdir(parents=True, exist_ok=True)
    env = make_env(config.env_id, hyper, config.seed)
    vec_normalize = env if isinstance(env, VecNormalize) else None
    if init is None:
        model = _build_model(config.algo, hyper, env, config.seed, out, source)
    else:
        model = _init_model(init, hyper, env, vec_normalize, config, out)
    run = RunRecord(
        algo=config.algo,
        env_id=config.env_id,
        seed=config.seed,
        total_timesteps=total,
        warm_start=config.warm_start,
        demos=str(config.demos) if config.demos else None,
        config_file=str(config.config_file) if config.config_file else None,
        hyperparameters={  # with --init, the init policy's env keywords
            **config.hyperparameters,
            **({"env_kwargs": dict(hyper.env_kwargs)} if init is not None else {}),
        },
        checkpoint_freq=config.checkpoint_freq,
        eval_freq=config.eval_freq,
        eval_episodes=config.eval_episodes,
        versions={name: version(name) for name in ("stable_baselines3", "torch", "gymnasium")},
        env_kwargs=dict(hyper.env_kwargs),
        init=portable(str(config.init)) if config.init is not None else None,
        built_by=built_by(seeds=[config.seed]),
    )
    run.write(out)

    result = TrainingResult(model, vec_normalize, out, 0, total, False)
    if demos is not None:
        warm = apply_warm_start(
            model,
            vec_normalize,
            demos,
            config.warm_start,
            bc_config,
            config.env_id,
            hyper.env_kwargs,
        )
        result.behaviour_cloning, result.seeding = warm.behaviour_cloning, warm.seeding
        if warm.behaviour_cloning is not None:
            run.behaviour_cloning = {**asdict(warm.behaviour_cloning), "config": asdict(bc_config)}
        if warm.seeding is not None:
            run.replay_seeding = asdict(warm.seeding)
    result.costs["warm_start"] = mean_cost(model, vec_normalize, run, hyper)
    run.costs = dict(result.costs)
    save_checkpoint(model, out / CHECKPOINT_DIR)
    return _learn(model, hyper, run, result, callbacks, config.progress, True, start)


def resume_training(
    out: Path,
    total_timesteps: int | None = None,
    callbacks: Sequence[BaseCallback] = (),
    progress: bool = True,
    algo: str | None = None,
    env_id: str | None = None,
) -> TrainingResult:
    """Continue the run in ``out`` from its checkpoint to ``total_timesteps`` agent steps.

    Parameters
    ----------
    out : Path
        The run's directory.
    total_timesteps : int, optional
        The total target counted from the start of the run; the run's own when None.
    callbacks, progress
        As for :func:`train`.
    algo, env_id : str, optional
        When given, checked against the run's (a guard against resuming the wrong run).

    Raises
    ------
    ValueError
        If ``out`` holds no run or no checkpoint, or ``algo``/``env_id`` differ from the run's.
    """
    start = time.perf_counter()
    if total_timesteps is not None and not (
        isinstance(total_timesteps, int) and total_timesteps >= 1
    ):
        raise ValueError(f"total_timesteps must be a positive integer, got {total_timesteps!r}")
    out = Path(out)
    run = RunRecord.read(out)
    if algo is not None and algo != run.algo:
        raise ValueError(f"{out} holds a {run.algo} run, not {algo}")
    if env_id is not None and canonical_env_id(env_id) != canonical_env_id(run.env_id):
        raise ValueError(f"{out} holds a run on {run.env_id}, not {env_id}")
    directory = latest_checkpoint(out)
    hyper = validate_hyperparameters(run.algo, run.hyperparameters, str(out / RUN_FILE))
    env = make_env(run.env_id, hyper, run.seed)
    if (directory / VECNORMALIZE_FILE).is_file():
        env = VecNormalize.load(str(directory / VECNORMALIZE_FILE), env)
    vec_normalize = env if isinstance(env, VecNormalize) else None
    model = algorithm_class(run.algo).load(
        directory / MODEL_FILE, env=env, tensorboard_log=str(out / TENSORBOARD_DIR)
    )
    if (directory / REPLAY_BUFFER_FILE).is_file():
        model.load_replay_buffer(directory / REPLAY_BUFFER_FILE)
    model.set_random_seed(run.seed + model.num_timesteps)
    if total_timesteps is not None:
        run.total_timesteps = total_timesteps
    result = TrainingResult(
        model,
        vec_normalize,
        out,
        model.num_timesteps,
        run.total_timesteps,
        False,
        costs=dict(run.costs),
    )
    return _learn(model, hyper, run, result, callbacks, progress, False, start)


def make_env(env_id: str, hyper: Hyperparameters, seed: int) -> VecEnv:
    """The training env: ``n_envs`` seeded copies, in VecNormalize when normalize is on."""
    env = make_vec_env(env_id, n_envs=hyper.n_envs, seed=seed, env_kwargs=hyper.env_kwargs)
    if hyper.normalize is None:
        return env
    gamma = hyper.algorithm_kwargs.get("gamma", 0.99)
    return VecNormalize(env, **{"gamma": gamma, **hyper.normalize})


def mean_cost(
    model: BaseAlgorithm, vec_normalize: VecNormalize | None, run: RunRecord, hyper: Hyperparameters
) -> float:
    """Mean J (minus the return) of ``run.eval_episodes`` deterministic episodes on a fresh
    raw env, reset with seeds ``run.seed + EVALUATION_SEED_OFFSET, ...``."""
    first = run.seed + EVALUATION_SEED_OFFSET
    result = evaluate_policy_cost(
        model,
        run.env_id,
        seeds=range(first, first + run.eval_episodes),
        env_kwargs=hyper.env_kwargs,
        normalize_observation=vec_normalize.normalize_obs if vec_normalize else None,
    )
    return result.mean("cost")


def _learn(
    model: BaseAlgorithm,
    hyper: Hyperparameters,
    run: RunRecord,
    result: TrainingResult,
    callbacks: Sequence[BaseCallback],
    progress: bool,
    reset: bool,
    start: float,
) -> TrainingResult:
    """Train to the run's target, handling Ctrl-C; write the artifacts and run.json."""
    out, total = result.out, run.total_timesteps
    own: list[BaseCallback] = []
    if run.checkpoint_freq > 0:
        own.append(PeriodicCheckpoint(out / CHECKPOINT_DIR, run.checkpoint_freq))
    if run.eval_freq > 0:
        own.append(
            evaluation_callback(
                model,
                run.env_id,
                hyper.env_kwargs,
                run.seed + EVALUATION_SEED_OFFSET,
                run.eval_episodes,
                run.eval_freq,
                out / EVALUATION_DIR,
            )
        )
    warmup = CriticWarmup(hyper.critic_warmup_steps) if hyper.critic_warmup_steps > 0 else None
    bar = TqdmProgress(total) if progress else None
    run.status = "training"
    run.write(out)
    try:
        if model.num_timesteps < total:
            model.learn(
                total - model.num_timesteps,
                callback=[*own, *([warmup] if warmup else []), *([bar] if bar else []), *callbacks],
                reset_num_timesteps=reset,
                tb_log_name=type(model).__name__,
            )
    except KeyboardInterrupt:
        save_checkpoint(model, out / CHECKPOINT_DIR)
        result.interrupted = True
        run.status = "interrupted"
    finally:
        if bar is not None:
            bar.close()
        if warmup is not None:
            warmup.release()  # also after an interruption (no _on_training_end then)
    result.num_timesteps = run.num_timesteps = model.num_timesteps
    if not result.interrupted:
        model.save(out / MODEL_FILE)
        if result.vec_normalize is not None:
            result.vec_normalize.save(str(out / VECNORMALIZE_FILE))
        save_checkpoint(model, out / CHECKPOINT_DIR)
        result.costs["final"] = mean_cost(model, result.vec_normalize, run, hyper)
        run.costs = dict(result.costs)
        run.status = "finished"
    run.wall_time_s += time.perf_counter() - start
    run.write(out)
    return result


def _load_init(config: TrainingConfig) -> TrainedAgent:
    """The policy of ``config.init``, checked against the run's algorithm, warm start and env."""
    if config.algo != "ppo":
        raise ValueError(
            f"--init starts PPO from a policy directory; {config.algo} cannot start from one: "
            "use --algo ppo"
        )
    if config.warm_start != "none":
        raise ValueError("--init already gives the starting policy: drop --warm-start")
    init = load_trained(Path(config.init), device="cpu")
    if init.run.algo != "ppo":
        raise ValueError(f"--init {config.init} holds a {init.run.algo} policy, not a PPO one")
    if canonical_env_id(init.run.env_id) != canonical_env_id(config.env_id):
        raise ValueError(
            f"--init {config.init} acts in {init.run.env_id}, training is on {config.env_id}: "
            f"pass --env {canonical_env_id(init.run.env_id)} (or leave --env out)"
        )
    return init


def _init_model(
    init: TrainedAgent,
    hyper: Hyperparameters,
    env: VecEnv,
    vec_normalize: VecNormalize | None,
    config: TrainingConfig,
    out: Path,
) -> BaseAlgorithm:
    """A PPO agent with ``init``'s policy (class, keywords, weights, observation statistics)
    and the hyperparameters' other settings (module docstring)."""
    normalized = vec_normalize is not None and vec_normalize.norm_obs
    statistics = init.vec_normalize is not None and init.vec_normalize.norm_obs
    if normalized != statistics:
        raise ValueError(
            f"--init {config.init} acts on "
            + ("normalized" if statistics else "raw")
            + " observations: set normalize's norm_obs to "
            + ("true" if statistics else "false")
            + " in the hyperparameters"
        )
    if normalized:
        vec_normalize.obs_rms = copy.deepcopy(init.vec_normalize.obs_rms)
    kwargs = copy.deepcopy(hyper.algorithm_kwargs)
    wanted = kwargs.pop("policy_kwargs", {})
    policy_kwargs = dict(init.model.policy_kwargs)
    if "log_std_init" in wanted:
        policy_kwargs["log_std_init"] = wanted["log_std_init"]
    try:
        model = algorithm_class("ppo")(
            type(init.model.policy),
            env,
            seed=config.seed,
            tensorboard_log=str(out / TENSORBOARD_DIR),
            policy_kwargs=policy_kwargs,
            **kwargs,
        )
    except (TypeError, ValueError, AssertionError) as error:
        raise ValueError(f"invalid PPO hyperparameters for --init: {error}") from error
    model.policy.load_state_dict(init.model.policy.state_dict())
    if "log_std_init" in wanted:
        with th.no_grad():
            model.policy.log_std.fill_(float(wanted["log_std_init"]))
    return model


def _build_model(
    algo: str, hyper: Hyperparameters, env: VecEnv, seed: int, out: Path, source: str
) -> BaseAlgorithm:
    cls = algorithm_class(algo)
    kwargs = copy.deepcopy(hyper.algorithm_kwargs)  # SB3 edits policy_kwargs in place
    if hyper.noise is not None:
        noise_type, noise_std = hyper.noise
        size = env.action_space.shape[0]
        kwargs["action_noise"] = NOISE_TYPES[noise_type](np.zeros(size), noise_std * np.ones(size))
    try:
        return cls(
            hyper.policy, env, seed=seed, tensorboard_log=str(out / TENSORBOARD_DIR), **kwargs
        )
    except (TypeError, ValueError, AssertionError) as error:
        raise ValueError(f"{source}: invalid {cls.__name__} hyperparameters: {error}") from error
