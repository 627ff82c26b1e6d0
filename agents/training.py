"""Stable-baselines3 training (PPO, SAC, TD3) on the MyBot envs, warm-started from DDP.

:func:`train` runs one training from a :class:`TrainingConfig`; :func:`resume_training`
continues an interrupted one; :func:`load_trained` loads a finished (or checkpointed) agent
with its observation normalization. The ``mybot train`` command is a thin layer over these.

Hyperparameters
---------------
One yaml file per algorithm in the RL Zoo style, keyed by env id (:func:`load_hyperparameters`;
``experiments/configs/{ppo,sac,td3}.yml``)::

    mybot_env:MyBotArm-v0:
      policy: MlpPolicy
      n_envs: 1                 # DummyVecEnv copies of the env
      normalize: true           # VecNormalize (true, false, or its keywords)
      n_timesteps: 50000        # default target when none is given
      env_kwargs: {}            # gym.make keywords
      behaviour_cloning: {}     # BehaviourCloningConfig fields (warm starts "bc", "bc+demos")
      noise_type: normal        # SAC/TD3 action noise: normal or ornstein-uhlenbeck
      noise_std: 0.1
      critic_warmup_steps: 0    # SAC/TD3: first agent steps that train the critic only
      learning_rate: 3.0e-4     # ... and any other keyword of the algorithm's constructor

``critic_warmup_steps`` (SAC, TD3): for the first K agent steps of RL the gradient steps train
the critic alone; the actor (and SAC's entropy coefficient) stays as the warm start left it while
it collects data. A behaviour-cloned actor otherwise starts climbing the gradient of a randomly
initialized critic, whose action gradients are orders of magnitude larger than those of the
MyBot rewards (about 1e-5 a step near the optimum), and loses the cloned policy.

Values must be plain yaml (numbers, strings, lists, mappings): unlike the RL Zoo nothing is
evaluated as Python. Unknown keys raise ValueError. ``env``, ``seed``, ``verbose`` and
``tensorboard_log`` are set by the training itself.

Warm starts (``warm_start``)
----------------------------
``"none"``; ``"bc"``: behaviour cloning of the policy on the demonstrations
(:mod:`agents.behaviour_cloning`, with DAgger rounds if ``dagger_iterations`` > 0);
``"demos"``: the demonstrations seed the replay buffer (SAC, TD3; :mod:`agents.replay_seeding`,
which also lowers ``learning_starts`` by the number of seeded transitions); ``"bc+demos"``:
both. Whenever demonstrations are used and observations are normalized, the VecNormalize
observation statistics are first fitted to the demonstration observations.

Artifacts in ``out``
--------------------
::

    OUT/run.json              settings, hyperparameters, warm-start results, status, costs
    OUT/model.zip             the final agent (SB3's zip: parameters + hyperparameters)
    OUT/vecnormalize.pkl      its VecNormalize statistics (when normalize is on)
    OUT/checkpoint/           the latest checkpoint: model.zip, vecnormalize.pkl,
                              replay_buffer.pkl (SAC/TD3), checkpoint.json (its step count)
    OUT/tb/                   TensorBoard logs (ALGO_1/ ...; rollout/, train/, eval/)
    OUT/eval/evaluations.npz  periodic deterministic evaluations (EvalCallback)

The ``.pkl`` files (and the zips' pickled parts) are SB3's own pickle format: loading one can
execute code, so only load files you trust (your own runs).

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
import inspect
import json
import os
import shutil
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from importlib.metadata import version
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
import yaml
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from tqdm import tqdm

import mybot_env  # noqa: F401  (registers the env ids)
from mybot.agents.behaviour_cloning import (
    BehaviourCloningConfig,
    BehaviourCloningResult,
    behaviour_clone,
    fit_observation_normalization,
)
from mybot.agents.demonstrations import Demonstrations, load_demonstrations
from mybot.agents.evaluation import evaluate_policy_cost
from mybot.agents.replay_seeding import SeedingResult, seed_replay_buffer

ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC, "td3": TD3}
WARM_STARTS: tuple[str, ...] = ("none", "bc", "demos", "bc+demos")

RUN_FILE = "run.json"
MODEL_FILE = "model.zip"
VECNORMALIZE_FILE = "vecnormalize.pkl"
REPLAY_BUFFER_FILE = "replay_buffer.pkl"
CHECKPOINT_DIR = "checkpoint"
CHECKPOINT_FILE = "checkpoint.json"

_OWN_KEYS = ("policy", "n_envs", "normalize", "n_timesteps", "env_kwargs", "behaviour_cloning")
_NOISE_KEYS = ("noise_type", "noise_std")
_OFF_POLICY_KEYS = (*_NOISE_KEYS, "critic_warmup_steps")
_NOISE_TYPES = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}
_NORMALIZE_KEYS = ("norm_obs", "norm_reward", "clip_obs", "clip_reward", "gamma", "epsilon")
_RESERVED_KEYS = {
    "env": "the env id (--env)",
    "seed": "the seed (--seed)",
    "verbose": "the training",
    "tensorboard_log": "the output directory (OUT/tb)",
    "_init_setup_model": "the training",
}


# ------------------------------------------------------------------------ hyperparameters
@dataclass(frozen=True)
class Hyperparameters:
    """A validated hyperparameter entry (see the module docstring for the yaml keys)."""

    policy: str
    n_envs: int
    normalize: dict[str, Any] | None
    """VecNormalize keywords, None without normalization."""
    n_timesteps: int | None
    env_kwargs: dict[str, Any]
    behaviour_cloning: dict[str, Any]
    noise: tuple[str, float] | None
    """(noise_type, noise_std) of SAC/TD3 action noise."""
    algorithm_kwargs: dict[str, Any]
    """The remaining keywords, passed to the algorithm's constructor."""
    critic_warmup_steps: int = 0
    """SAC/TD3: agent steps during which gradient steps train the critic only."""


def validate_hyperparameters(
    algo: str, entry: Mapping[str, Any], source: str = "hyperparameters"
) -> Hyperparameters:
    """Check one env's hyperparameter entry for ``algo``; ``source`` names it in errors.

    Raises
    ------
    ValueError
        For an unknown algorithm, unknown or reserved keys, or a malformed own key.
    """
    cls = _algorithm(algo)
    if not isinstance(entry, Mapping):
        raise ValueError(f"{source}: expected a mapping of hyperparameters, got {entry!r}")
    constructor = set(inspect.signature(cls.__init__).parameters) - {"self", "policy"}
    constructor -= set(_RESERVED_KEYS)
    off_policy = issubclass(cls, OffPolicyAlgorithm)
    own = set(_OWN_KEYS) | (set(_OFF_POLICY_KEYS) if off_policy else set())
    for key in entry:
        if key in _RESERVED_KEYS:
            raise ValueError(f"{source}: {key!r} is set by {_RESERVED_KEYS[key]}; remove it")
        if key not in constructor | own:
            raise ValueError(
                f"{source}: unknown {algo} hyperparameter {key!r}. Allowed: "
                f"{', '.join(sorted(own))} and {cls.__name__}'s keywords "
                f"{', '.join(sorted(constructor))}"
            )
    policy = entry.get("policy", "MlpPolicy")
    if policy not in cls.policy_aliases:
        raise ValueError(
            f"{source}: policy must be one of {sorted(cls.policy_aliases)}, got {policy!r}"
        )
    n_envs = entry.get("n_envs", 1)
    if not (isinstance(n_envs, int) and n_envs >= 1):
        raise ValueError(f"{source}: n_envs must be a positive integer, got {n_envs!r}")
    n_timesteps = entry.get("n_timesteps")
    if n_timesteps is not None and not (isinstance(n_timesteps, int) and n_timesteps >= 1):
        raise ValueError(f"{source}: n_timesteps must be a positive integer, got {n_timesteps!r}")
    for key in ("env_kwargs", "behaviour_cloning", "policy_kwargs", "replay_buffer_kwargs"):
        if key in entry and not isinstance(entry[key], Mapping):
            raise ValueError(
                f"{source}: {key} must be a yaml mapping (e.g. {key}: {{name: value}}), got "
                f"{entry[key]!r}; Python expressions are not evaluated"
            )
    bc_fields = {f.name for f in fields(BehaviourCloningConfig)} - {"seed"}
    unknown = set(entry.get("behaviour_cloning", {})) - bc_fields
    if unknown:
        raise ValueError(
            f"{source}: unknown behaviour_cloning keys {sorted(unknown)}; allowed: "
            f"{sorted(bc_fields)}"
        )
    BehaviourCloningConfig(**entry.get("behaviour_cloning", {}))  # validates the values
    normalize = _normalize_kwargs(entry.get("normalize", False), source)
    noise = None
    if "noise_type" in entry or "noise_std" in entry:
        noise_type, noise_std = entry.get("noise_type", "normal"), entry.get("noise_std")
        if noise_type not in _NOISE_TYPES:
            raise ValueError(
                f"{source}: noise_type must be one of {sorted(_NOISE_TYPES)}, got {noise_type!r}"
            )
        if not (isinstance(noise_std, int | float) and noise_std > 0):
            raise ValueError(f"{source}: noise_std must be a positive number, got {noise_std!r}")
        noise = (noise_type, float(noise_std))
    critic_warmup_steps = entry.get("critic_warmup_steps", 0)
    if not (isinstance(critic_warmup_steps, int) and critic_warmup_steps >= 0):
        raise ValueError(
            f"{source}: critic_warmup_steps must be an integer >= 0, got {critic_warmup_steps!r}"
        )
    return Hyperparameters(
        policy=policy,
        n_envs=n_envs,
        normalize=normalize,
        n_timesteps=n_timesteps,
        env_kwargs=dict(entry.get("env_kwargs", {})),
        behaviour_cloning=dict(entry.get("behaviour_cloning", {})),
        noise=noise,
        algorithm_kwargs={key: value for key, value in entry.items() if key in constructor},
        critic_warmup_steps=critic_warmup_steps,
    )


def load_hyperparameters(path: Path, algo: str, env_id: str) -> dict[str, Any]:
    """Read ``env_id``'s entry of an RL-Zoo-style yaml file, validated for ``algo``.

    ``"MyBotArm-v0"`` and ``"mybot_env:MyBotArm-v0"`` name the same entry.

    Raises
    ------
    ValueError
        If the file is missing or not valid yaml, has no entry for the env, or the entry is
        invalid (:func:`validate_hyperparameters`).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"hyperparameter file {path} does not exist")
    try:
        content = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ValueError(f"{path} is not valid yaml: {error}") from error
    if not isinstance(content, Mapping):
        raise ValueError(f"{path}: expected a mapping from env ids to hyperparameters")
    matches = [key for key in content if _canonical(str(key)) == _canonical(env_id)]
    if not matches:
        raise ValueError(
            f"{path} has no hyperparameters for {env_id!r}; its env ids: "
            f"{', '.join(map(str, content)) or 'none'}"
        )
    if len(matches) > 1:
        raise ValueError(f"{path} has several entries for {env_id!r}: {matches}")
    entry = content[matches[0]] or {}
    validate_hyperparameters(algo, entry, f"{path} [{matches[0]}]")
    return dict(entry)


# --------------------------------------------------------------------- config and result
@dataclass(frozen=True)
class TrainingConfig:
    """One training run.

    Parameters
    ----------
    algo : {"ppo", "sac", "td3"}
    env_id : str
        A registered id, e.g. ``"mybot_env:MyBotArm-v0"``.
    out : Path
        Output directory (see the module docstring); must not hold a run already.
    hyperparameters : mapping
        One env's entry (:func:`load_hyperparameters`); SB3's defaults where empty.
    total_timesteps : int, optional
        Agent steps to train for; the entry's ``n_timesteps`` when None.
    seed : int
    warm_start : {"none", "bc", "demos", "bc+demos"}
    demos : Path, optional
        Demonstration directory (:mod:`agents.demonstrations`), needed by every warm start
        but "none".
    dagger_iterations : int, optional
        Overrides the entry's ``behaviour_cloning.dagger_iterations``; DAgger labels with
        :class:`agents.expert.DDPExpert` in the demonstrations' expert mode.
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


# --------------------------------------------------------------------------- callbacks
class TqdmProgress(BaseCallback):
    """A tqdm bar of agent steps toward the target (SB3's own bar needs ``rich``)."""

    def __init__(self, total_timesteps: int) -> None:
        super().__init__()
        self.total_timesteps = total_timesteps
        self.bar: tqdm | None = None

    def _on_training_start(self) -> None:
        self.bar = tqdm(total=self.total_timesteps, initial=self.num_timesteps, unit="step")

    def _on_step(self) -> bool:
        assert self.bar is not None
        self.bar.update(self.num_timesteps - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        """Close the bar (also after an interruption, when training never ends)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None


class _PeriodicCheckpoint(BaseCallback):
    """Rewrites the checkpoint every ``every`` agent steps (n_envs steps per call)."""

    def __init__(self, directory: Path, every: int) -> None:
        super().__init__()
        self.directory, self.every = directory, every
        self.last = 0

    def _on_training_start(self) -> None:
        self.last = self.num_timesteps

    def _on_step(self) -> bool:
        if self.num_timesteps - self.last >= self.every:
            save_checkpoint(self.model, self.directory)
            self.last = self.num_timesteps
        return True


class _CriticWarmup(BaseCallback):
    """Freezes the actor (and SAC's entropy coefficient) for the first ``steps`` agent steps.

    During them the agent acts with its (cloned) actor and its exploration noise, and every
    gradient step trains the critic as usual, but the actor's and the entropy coefficient's
    optimizer steps are skipped: their gradients are computed and dropped (the Adam states are
    left untouched). Target networks keep their Polyak updates (a frozen actor's target stays
    equal to it). Counted in ``num_timesteps``, so a resumed run continues the same schedule.
    """

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = steps
        self.frozen: list[th.optim.Optimizer] = []

    def _on_training_start(self) -> None:
        if self.num_timesteps < self.steps:
            optimizers = [self.model.actor.optimizer]
            if getattr(self.model, "ent_coef_optimizer", None) is not None:
                optimizers.append(self.model.ent_coef_optimizer)
            for optimizer in optimizers:
                optimizer.step = _skip_step  # an instance attribute shadows the method
            self.frozen = optimizers

    def _on_step(self) -> bool:
        if self.frozen and self.num_timesteps >= self.steps:
            self.release()
        return True

    def _on_training_end(self) -> None:
        self.release()

    def release(self) -> None:
        """Restore the optimizers' own ``step``."""
        for optimizer in self.frozen:
            del optimizer.step
        self.frozen = []


def _skip_step(*args: Any, **kwargs: Any) -> None:
    return None


# -------------------------------------------------------------------------- public API
def train(config: TrainingConfig, callbacks: Sequence[BaseCallback] = ()) -> TrainingResult:
    """Train an agent from scratch or from a warm start (see the module docstring).

    ``callbacks`` are SB3 callbacks added to the training's own.

    Raises
    ------
    ValueError
        For an unknown algorithm or warm start, invalid hyperparameters, a missing target
        (no ``total_timesteps`` nor ``n_timesteps``), a warm start without demonstrations (or
        demonstrations without a warm start), replay seeding with PPO, demonstrations of
        another env, or an ``out`` that already holds a run.
    """
    cls = _algorithm(config.algo)
    if config.warm_start not in WARM_STARTS:
        raise ValueError(f"warm_start must be one of {WARM_STARTS}, got {config.warm_start!r}")
    source = str(config.config_file or "hyperparameters")
    hyper = validate_hyperparameters(config.algo, config.hyperparameters, source)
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
    uses_bc = config.warm_start in ("bc", "bc+demos")
    seeds_buffer = config.warm_start in ("demos", "bc+demos")
    if config.warm_start == "none" and config.demos is not None:
        raise ValueError(
            "demonstrations were given but warm_start is 'none': choose --warm-start bc, "
            "demos or bc+demos, or drop --demos"
        )
    if config.warm_start != "none" and config.demos is None:
        raise ValueError(
            f"warm start {config.warm_start!r} needs demonstrations: pass --demos DIR (collect "
            "them with `mybot demos`)"
        )
    if seeds_buffer and not issubclass(cls, OffPolicyAlgorithm):
        raise ValueError(
            f"warm start {config.warm_start!r} seeds a replay buffer, which {config.algo} has "
            "not: use --warm-start bc with ppo, or --algo sac/td3"
        )
    bc_config = BehaviourCloningConfig(**hyper.behaviour_cloning, seed=config.seed)
    if config.dagger_iterations is not None:
        bc_config = replace(bc_config, dagger_iterations=config.dagger_iterations)
    out = Path(config.out)
    if (out / RUN_FILE).exists():
        raise ValueError(
            f"{out} already holds a run ({RUN_FILE}): continue it with --resume or choose "
            "another --out"
        )
    demos = _load_compatible_demonstrations(config, hyper) if config.demos else None

    out.mkdir(parents=True, exist_ok=True)
    env = _make_env(config.env_id, hyper, config.seed)
    vec_normalize = env if isinstance(env, VecNormalize) else None
    model = _build_model(cls, hyper, env, config.seed, out, source)
    run: dict[str, Any] = {
        "algo": config.algo,
        "env_id": config.env_id,
        "seed": config.seed,
        "total_timesteps": total,
        "warm_start": config.warm_start,
        "demos": str(config.demos) if config.demos else None,
        "config_file": str(config.config_file) if config.config_file else None,
        "hyperparameters": dict(config.hyperparameters),
        "checkpoint_freq": config.checkpoint_freq,
        "eval_freq": config.eval_freq,
        "eval_episodes": config.eval_episodes,
        "versions": {name: version(name) for name in ("stable_baselines3", "torch", "gymnasium")},
        "status": "warm start",
        "num_timesteps": 0,
    }
    _write_json(out / RUN_FILE, run)

    result = TrainingResult(model, vec_normalize, out, 0, total, False)
    if demos is not None:
        if vec_normalize is not None:
            fit_observation_normalization(vec_normalize, demos.observations)
        if uses_bc:
            result.behaviour_cloning = _clone(model, demos, bc_config, vec_normalize, config, hyper)
            run["behaviour_cloning"] = {
                **asdict(result.behaviour_cloning),
                "config": asdict(bc_config),
            }
        if seeds_buffer:
            result.seeding = seed_replay_buffer(model, demos)
            run["replay_seeding"] = asdict(result.seeding)
    result.costs["warm_start"] = _mean_cost(
        model, vec_normalize, config.env_id, hyper, config.eval_episodes, config.seed
    )
    run["costs"] = dict(result.costs)
    save_checkpoint(model, out / CHECKPOINT_DIR)
    return _learn(model, hyper, run, result, callbacks, config.progress, reset=True)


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
    if total_timesteps is not None and not (
        isinstance(total_timesteps, int) and total_timesteps >= 1
    ):
        raise ValueError(f"total_timesteps must be a positive integer, got {total_timesteps!r}")
    out = Path(out)
    run = _read_run(out)
    if algo is not None and algo != run["algo"]:
        raise ValueError(f"{out} holds a {run['algo']} run, not {algo}")
    if env_id is not None and _canonical(env_id) != _canonical(run["env_id"]):
        raise ValueError(f"{out} holds a run on {run['env_id']}, not {env_id}")
    directory = _checkpoint_directory(out)
    cls = _algorithm(run["algo"])
    hyper = validate_hyperparameters(run["algo"], run["hyperparameters"], str(out / RUN_FILE))
    env = _make_env(run["env_id"], hyper, run["seed"])
    if (directory / VECNORMALIZE_FILE).is_file():
        env = VecNormalize.load(str(directory / VECNORMALIZE_FILE), env)
    vec_normalize = env if isinstance(env, VecNormalize) else None
    model = cls.load(directory / MODEL_FILE, env=env, tensorboard_log=str(out / "tb"))
    if (directory / REPLAY_BUFFER_FILE).is_file():
        model.load_replay_buffer(directory / REPLAY_BUFFER_FILE)
    model.set_random_seed(run["seed"] + model.num_timesteps)
    if total_timesteps is not None:
        run["total_timesteps"] = total_timesteps
    total = run["total_timesteps"]
    result = TrainingResult(
        model, vec_normalize, out, model.num_timesteps, total, False, costs=run.get("costs", {})
    )
    return _learn(model, hyper, run, result, callbacks, progress, reset=False)


@dataclass
class TrainedAgent:
    """A trained agent with its observation normalization: ``predict`` takes raw observations.

    Attributes
    ----------
    model : BaseAlgorithm
    vec_normalize : VecNormalize or None
        Loaded statistics, with ``training=False`` and ``norm_reward=False``.
    run : dict
        The run's run.json.
    """

    model: BaseAlgorithm
    vec_normalize: VecNormalize | None
    run: dict[str, Any]

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """SB3's ``predict`` on a raw observation (46,) or batch (n, 46), normalized first."""
        if self.vec_normalize is not None:
            observation = self.vec_normalize.normalize_obs(np.asarray(observation))
        return self.model.predict(observation, state, episode_start, deterministic)


def load_trained(out: Path, checkpoint: bool = False, device: str = "auto") -> TrainedAgent:
    """Load the agent of the run in ``out``: its final model, or its latest checkpoint.

    Only load runs you trust: the zip and .pkl files are unpickled (see the module docstring).

    Raises
    ------
    ValueError
        If ``out`` holds no run, or (without ``checkpoint``) the run has not finished.
    """
    out = Path(out)
    run = _read_run(out)
    directory = _checkpoint_directory(out) if checkpoint else out
    if not (directory / MODEL_FILE).is_file():
        raise ValueError(
            f"{out} has no final {MODEL_FILE} (run status: {run.get('status')!r}); load its "
            "latest checkpoint with load_trained(out, checkpoint=True) or resume it"
        )
    model = _algorithm(run["algo"]).load(directory / MODEL_FILE, device=device)
    vec_normalize = None
    if (directory / VECNORMALIZE_FILE).is_file():
        hyper = validate_hyperparameters(run["algo"], run["hyperparameters"], str(out / RUN_FILE))
        venv = make_vec_env(run["env_id"], n_envs=1, env_kwargs=hyper.env_kwargs)
        vec_normalize = VecNormalize.load(str(directory / VECNORMALIZE_FILE), venv)
        vec_normalize.training = False
        vec_normalize.norm_reward = False
    return TrainedAgent(model, vec_normalize, run)


def save_checkpoint(model: BaseAlgorithm, directory: Path) -> None:
    """Write model, VecNormalize statistics and replay buffer to ``directory``, atomically.

    The files go to ``directory.tmp`` first, which then replaces ``directory`` (the previous
    checkpoint stays readable as ``directory.old`` until the swap is done).
    """
    directory = Path(directory)
    staging = directory.with_name(directory.name + ".tmp")
    previous = directory.with_name(directory.name + ".old")
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    model.save(staging / MODEL_FILE)
    if getattr(model, "replay_buffer", None) is not None:
        model.save_replay_buffer(staging / REPLAY_BUFFER_FILE)
    vec_normalize = model.get_vec_normalize_env()
    if vec_normalize is not None:
        vec_normalize.save(str(staging / VECNORMALIZE_FILE))
    _write_json(staging / CHECKPOINT_FILE, {"num_timesteps": model.num_timesteps})
    shutil.rmtree(previous, ignore_errors=True)
    if directory.exists():
        os.replace(directory, previous)
    os.replace(staging, directory)
    shutil.rmtree(previous, ignore_errors=True)


# ---------------------------------------------------------------------------- internals
def _learn(
    model: BaseAlgorithm,
    hyper: Hyperparameters,
    run: dict[str, Any],
    result: TrainingResult,
    callbacks: Sequence[BaseCallback],
    progress: bool,
    reset: bool,
) -> TrainingResult:
    """Train to the run's target, handling Ctrl-C; write the artifacts and run.json."""
    out, total = result.out, run["total_timesteps"]
    own: list[BaseCallback] = []
    if run["checkpoint_freq"] > 0:
        own.append(_PeriodicCheckpoint(out / CHECKPOINT_DIR, run["checkpoint_freq"]))
    if run["eval_freq"] > 0:
        own.append(_evaluation_callback(model, hyper, run, out))
    if hyper.critic_warmup_steps > 0:
        own.append(_CriticWarmup(hyper.critic_warmup_steps))
    bar = TqdmProgress(total) if progress else None
    run["status"] = "training"
    _write_json(out / RUN_FILE, run)
    try:
        if model.num_timesteps < total:
            model.learn(
                total - model.num_timesteps,
                callback=[*own, *([bar] if bar else []), *callbacks],
                reset_num_timesteps=reset,
                tb_log_name=type(model).__name__,
            )
    except KeyboardInterrupt:
        save_checkpoint(model, out / CHECKPOINT_DIR)
        result.interrupted = True
        run["status"] = "interrupted"
    finally:
        if bar is not None:
            bar.close()
        for callback in own:
            if isinstance(callback, _CriticWarmup):
                callback.release()  # also after an interruption (no _on_training_end then)
    result.num_timesteps = run["num_timesteps"] = model.num_timesteps
    if not result.interrupted:
        model.save(out / MODEL_FILE)
        if result.vec_normalize is not None:
            result.vec_normalize.save(str(out / VECNORMALIZE_FILE))
        save_checkpoint(model, out / CHECKPOINT_DIR)
        result.costs["final"] = _mean_cost(
            model, result.vec_normalize, run["env_id"], hyper, run["eval_episodes"], run["seed"]
        )
        run["costs"] = dict(result.costs)
        run["status"] = "finished"
    _write_json(out / RUN_FILE, run)
    return result


def _algorithm(algo: str) -> type[BaseAlgorithm]:
    if algo not in ALGORITHMS:
        raise ValueError(f"algo must be one of {sorted(ALGORITHMS)}, got {algo!r}")
    return ALGORITHMS[algo]


def _canonical(env_id: str) -> str:
    """An env id without its ``module:`` prefix."""
    return env_id.split(":")[-1]


def _normalize_kwargs(value: Any, source: str) -> dict[str, Any] | None:
    if value is True:
        return {}
    if value is False or value is None:
        return None
    if isinstance(value, Mapping):
        unknown = set(value) - set(_NORMALIZE_KEYS)
        if unknown:
            raise ValueError(
                f"{source}: unknown normalize keys {sorted(unknown)}; VecNormalize takes "
                f"{list(_NORMALIZE_KEYS)}"
            )
        return dict(value)
    raise ValueError(
        f"{source}: normalize must be true, false or a mapping of VecNormalize keywords, got "
        f"{value!r}"
    )


def _make_env(env_id: str, hyper: Hyperparameters, seed: int) -> VecEnv:
    env = make_vec_env(env_id, n_envs=hyper.n_envs, seed=seed, env_kwargs=hyper.env_kwargs)
    if hyper.normalize is None:
        return env
    gamma = hyper.algorithm_kwargs.get("gamma", 0.99)
    return VecNormalize(env, **{"gamma": gamma, **hyper.normalize})


def _build_model(
    cls: type[BaseAlgorithm],
    hyper: Hyperparameters,
    env: VecEnv,
    seed: int,
    out: Path,
    source: str,
) -> BaseAlgorithm:
    kwargs = copy.deepcopy(hyper.algorithm_kwargs)  # SB3 edits policy_kwargs in place
    if hyper.noise is not None:
        noise_type, noise_std = hyper.noise
        size = env.action_space.shape[0]
        kwargs["action_noise"] = _NOISE_TYPES[noise_type](np.zeros(size), noise_std * np.ones(size))
    try:
        return cls(hyper.policy, env, seed=seed, tensorboard_log=str(out / "tb"), **kwargs)
    except (TypeError, ValueError, AssertionError) as error:
        raise ValueError(f"{source}: invalid {cls.__name__} hyperparameters: {error}") from error


def _load_compatible_demonstrations(
    config: TrainingConfig, hyper: Hyperparameters
) -> Demonstrations:
    """Load ``config.demos`` and check that they come from the training's env."""
    directory = Path(config.demos)
    if not directory.is_dir():
        raise ValueError(
            f"demonstration directory {directory} does not exist: collect demonstrations with "
            f"`mybot demos --env {config.env_id} --out {directory}`"
        )
    demos = load_demonstrations(directory)
    recorded = str(demos.metadata.get("env_id"))
    if _canonical(recorded) != _canonical(config.env_id):
        raise ValueError(
            f"the demonstrations in {directory} were collected on {recorded}, but training is "
            f"on {config.env_id}: collect demonstrations of {config.env_id}"
        )
    space = gym.make(config.env_id, **hyper.env_kwargs).observation_space
    if demos.observations.shape[1:] != space.shape:
        raise ValueError(
            f"the demonstrations in {directory} have observations of shape "
            f"{demos.observations.shape[1:]}, but {config.env_id} observes {space.shape}"
        )
    recorded_kwargs = demos.metadata.get("env_kwargs", {})
    if json.loads(json.dumps(hyper.env_kwargs)) != recorded_kwargs:
        warnings.warn(
            f"the demonstrations in {directory} were collected with env_kwargs "
            f"{recorded_kwargs}, training uses {hyper.env_kwargs}",
            stacklevel=3,
        )
    return demos


def _clone(
    model: BaseAlgorithm,
    demos: Demonstrations,
    bc_config: BehaviourCloningConfig,
    vec_normalize: VecNormalize | None,
    config: TrainingConfig,
    hyper: Hyperparameters,
) -> BehaviourCloningResult:
    if not bc_config.dagger_iterations:
        return behaviour_clone(model, demos, bc_config, vec_normalize)
    from mybot.agents.expert import EXPERT_MODES, DDPExpert

    mode = demos.metadata.get("expert", {}).get("mode", "closed_loop")
    expert = DDPExpert(
        config.env_id,
        mode=mode if mode in EXPERT_MODES else "closed_loop",
        env_kwargs=hyper.env_kwargs,
    )
    env = gym.make(config.env_id, **hyper.env_kwargs)
    try:
        return behaviour_clone(model, demos, bc_config, vec_normalize, expert=expert, env=env)
    finally:
        env.close()
        expert.close()


def _mean_cost(
    model: BaseAlgorithm,
    vec_normalize: VecNormalize | None,
    env_id: str,
    hyper: Hyperparameters,
    episodes: int,
    seed: int,
) -> float:
    """Mean J (minus the return) of deterministic episodes, on a fresh raw env."""
    result = evaluate_policy_cost(
        model,
        env_id,
        seeds=range(seed + 10_000, seed + 10_000 + episodes),
        env_kwargs=hyper.env_kwargs,
        normalize_observation=vec_normalize.normalize_obs if vec_normalize else None,
    )
    return result.mean("cost")


def _evaluation_callback(
    model: BaseAlgorithm, hyper: Hyperparameters, run: dict[str, Any], out: Path
) -> EvalCallback:
    """SB3's EvalCallback on a copy of the env sharing the training's normalization."""
    eval_env: VecEnv = make_vec_env(
        run["env_id"], n_envs=1, seed=run["seed"] + 10_000, env_kwargs=hyper.env_kwargs
    )
    if model.get_vec_normalize_env() is not None:
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False)
    return EvalCallback(
        eval_env,
        n_eval_episodes=run["eval_episodes"],
        eval_freq=max(run["eval_freq"] // model.n_envs, 1),
        log_path=str(out / "eval"),
        deterministic=True,
        verbose=0,
    )


def _read_run(out: Path) -> dict[str, Any]:
    path = out / RUN_FILE
    if not path.is_file():
        raise ValueError(f"{out} holds no training run ({RUN_FILE} is missing)")
    return json.loads(path.read_text())


def _checkpoint_directory(out: Path) -> Path:
    """The latest complete checkpoint (``checkpoint``, or ``checkpoint.old`` mid-swap)."""
    for name in (CHECKPOINT_DIR, CHECKPOINT_DIR + ".old"):
        if (out / name / CHECKPOINT_FILE).is_file():
            return out / name
    raise ValueError(
        f"{out} has no checkpoint to resume from ({CHECKPOINT_DIR}/{CHECKPOINT_FILE} is "
        "missing; the run stopped before its warm start ended): delete it, or choose another "
        "--out, and start the run again"
    )


def _write_json(path: Path, content: dict[str, Any]) -> None:
    staging = path.with_name(path.name + ".tmp")
    staging.write_text(json.dumps(content, indent=2, default=str))
    os.replace(staging, path)
