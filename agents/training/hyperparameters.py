"""Hyperparameter files in the RL Baselines3 Zoo format, and their validation.

One yaml file per algorithm (``experiments/configs/{ppo,sac,td3}.yml``), readable both by
``mybot train`` (:func:`load_hyperparameters`) and by RL Zoo
(``python -m rl_zoo3.train --algo ppo --env MyBotArm-v0 --gym-packages mybot_env -conf
experiments/configs/ppo.yml``)::

    MyBotArm-v0:                # the bare registered id, as RL Zoo looks it up
      policy: MlpPolicy
      n_envs: 1                 # DummyVecEnv copies of the env
      normalize: true           # VecNormalize (true, false, or a mapping of its keywords)
      n_timesteps: 50000        # default target when none is given
      env_kwargs: {}            # gym.make keywords
      noise_type: normal        # SAC/TD3 action noise: normal or ornstein-uhlenbeck
      noise_std: 0.1
      learning_rate: 3.0e-4     # ... and any other keyword of the algorithm's constructor

    mybot:                      # the project's own keys, per env id (RL Zoo ignores them)
      MyBotArm-v0:
        behaviour_cloning: {}   # BehaviourCloningConfig fields (warm starts "bc", "bc+demos")
        critic_warmup_steps: 0  # SAC/TD3: first agent steps that train the critic only

RL Zoo hands every key of an env's entry it does not handle itself to the SB3 constructor,
so the project's own keys (:data:`PROJECT_KEYS`) live in the separate :data:`PROJECT_SECTION`
mapping; :func:`load_hyperparameters` merges the two into one flat mapping, the form that
:func:`validate_hyperparameters`, :class:`~mybot.agents.training.trainer.TrainingConfig` and
run.json use.

``critic_warmup_steps`` (SAC, TD3): for the first K agent steps of RL the gradient steps train
the critic alone; the actor (and SAC's entropy coefficient) stays as the warm start left it while
it collects data. A behaviour-cloned actor otherwise starts climbing the gradient of a randomly
initialized critic, whose action gradients are orders of magnitude larger than those of the
MyBot rewards near the optimum, and loses the cloned policy.

Values must be plain yaml (numbers, strings, lists, mappings): unlike RL Zoo nothing is
evaluated as Python. Unknown keys raise ValueError. ``env``, ``seed``, ``verbose`` and
``tensorboard_log`` are set by the training itself.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

from mybot.agents.algorithms import ALGORITHM_NAMES, OFF_POLICY_ALGORITHMS, algorithm_class
from mybot.agents.behaviour_cloning import BehaviourCloningConfig

ALGORITHMS: dict[str, type[BaseAlgorithm]] = {
    name: algorithm_class(name) for name in ALGORITHM_NAMES
}
"""The SB3 class of each name of :data:`mybot.agents.algorithms.ALGORITHM_NAMES`."""

PROJECT_SECTION = "mybot"
"""The top-level key of a hyperparameter file that holds the project's own keys per env id."""
PROJECT_KEYS: tuple[str, ...] = ("behaviour_cloning", "critic_warmup_steps")
"""Keys that RL Zoo does not know (it would pass them to the SB3 constructor)."""

_ZOO_KEYS = ("policy", "n_envs", "normalize", "n_timesteps", "env_kwargs")
_NOISE_KEYS = ("noise_type", "noise_std")
NOISE_TYPES = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}
_NORMALIZE_KEYS = ("norm_obs", "norm_reward", "clip_obs", "clip_reward", "gamma", "epsilon")
_RESERVED_KEYS = {
    "env": "the env id (--env)",
    "seed": "the seed (--seed)",
    "verbose": "the training",
    "tensorboard_log": "the output directory (OUT/tb)",
    "_init_setup_model": "the training",
}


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


def canonical_env_id(env_id: str) -> str:
    """An env id without its ``module:`` prefix ("mybot_env:MyBotArm-v0" -> "MyBotArm-v0")."""
    return env_id.split(":")[-1]


def validate_hyperparameters(
    algo: str, entry: Mapping[str, Any], source: str = "hyperparameters"
) -> Hyperparameters:
    """Check one env's flat hyperparameter mapping for ``algo``; ``source`` names it in errors.

    Raises
    ------
    ValueError
        For an unknown algorithm, unknown or reserved keys, or a malformed own key.
    """
    cls = algorithm_class(algo)
    if not isinstance(entry, Mapping):
        raise ValueError(f"{source}: expected a mapping of hyperparameters, got {entry!r}")
    constructor = set(inspect.signature(cls.__init__).parameters) - {"self", "policy"}
    constructor -= set(_RESERVED_KEYS)
    off_policy = algo in OFF_POLICY_ALGORITHMS
    own = {*_ZOO_KEYS, "behaviour_cloning"} | (
        {*_NOISE_KEYS, "critic_warmup_steps"} if off_policy else set()
    )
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
    critic_warmup_steps = entry.get("critic_warmup_steps", 0)
    if not (isinstance(critic_warmup_steps, int) and critic_warmup_steps >= 0):
        raise ValueError(
            f"{source}: critic_warmup_steps must be an integer >= 0, got {critic_warmup_steps!r}"
        )
    return Hyperparameters(
        policy=policy,
        n_envs=n_envs,
        normalize=_normalize_kwargs(entry.get("normalize", False), source),
        n_timesteps=n_timesteps,
        env_kwargs=dict(entry.get("env_kwargs", {})),
        behaviour_cloning=dict(entry.get("behaviour_cloning", {})),
        noise=_noise(entry, source),
        algorithm_kwargs={key: value for key, value in entry.items() if key in constructor},
        critic_warmup_steps=critic_warmup_steps,
    )


def load_hyperparameters(path: Path, algo: str, env_id: str) -> dict[str, Any]:
    """Read ``env_id``'s entry of a hyperparameter file, merged with its :data:`PROJECT_SECTION`
    entry and validated for ``algo`` (see the module docstring for the layout).

    ``env_id`` may be given bare (``"MyBotArm-v0"``) or with its module
    (``"mybot_env:MyBotArm-v0"``); the file's keys are bare ids, as RL Zoo needs them.

    Raises
    ------
    ValueError
        If the file is missing or not valid yaml, keys an env by a prefixed id, has no entry
        for the env, puts a project key into the RL Zoo entry, or the merged entry is invalid
        (:func:`validate_hyperparameters`).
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
    for key in content:
        if ":" in str(key):
            raise ValueError(
                f"{path}: key {key!r}: write the bare env id {canonical_env_id(str(key))!r} "
                "(RL Zoo looks entries up by the registered id without its module)"
            )
    name = canonical_env_id(env_id)
    env_ids = [str(key) for key in content if key != PROJECT_SECTION]
    if name not in env_ids:
        raise ValueError(
            f"{path} has no hyperparameters for {env_id!r}; its env ids: "
            f"{', '.join(env_ids) or 'none'}"
        )
    entry = content[name] or {}
    source = f"{path} [{name}]"
    if not isinstance(entry, Mapping):
        raise ValueError(f"{source}: expected a mapping of hyperparameters, got {entry!r}")
    misplaced = sorted(set(entry) & set(PROJECT_KEYS))
    if misplaced:
        raise ValueError(
            f"{source}: {misplaced} belong in the {PROJECT_SECTION!r} section "
            f"({PROJECT_SECTION}: {{{name}: {{{misplaced[0]}: ...}}}}): RL Zoo passes every key "
            "of an env's entry to the SB3 constructor"
        )
    if "noise_std" in entry and "noise_type" not in entry:
        raise ValueError(f"{source}: noise_std needs a noise_type (normal or ornstein-uhlenbeck)")
    project = _project_entry(content.get(PROJECT_SECTION), name, path)
    merged = {**entry, **project}
    validate_hyperparameters(algo, merged, source)
    return merged


def _project_entry(section: Any, name: str, path: Path) -> dict[str, Any]:
    """The :data:`PROJECT_SECTION` entry of env ``name`` (empty when there is none)."""
    if section is None:
        return {}
    if not isinstance(section, Mapping):
        raise ValueError(f"{path}: {PROJECT_SECTION} must map env ids to the project's keys")
    entry = section.get(name) or {}
    source = f"{path} [{PROJECT_SECTION}][{name}]"
    if not isinstance(entry, Mapping):
        raise ValueError(f"{source}: expected a mapping, got {entry!r}")
    unknown = sorted(set(entry) - set(PROJECT_KEYS))
    if unknown:
        raise ValueError(
            f"{source}: unknown keys {unknown}; this section takes {list(PROJECT_KEYS)} "
            "(SB3 and RL Zoo keys go into the env's own entry)"
        )
    return dict(entry)


def _noise(entry: Mapping[str, Any], source: str) -> tuple[str, float] | None:
    if "noise_type" not in entry and "noise_std" not in entry:
        return None
    noise_type, noise_std = entry.get("noise_type", "normal"), entry.get("noise_std")
    if noise_type not in NOISE_TYPES:
        raise ValueError(
            f"{source}: noise_type must be one of {sorted(NOISE_TYPES)}, got {noise_type!r}"
        )
    if not (isinstance(noise_std, int | float) and noise_std > 0):
        raise ValueError(f"{source}: noise_std must be a positive number, got {noise_std!r}")
    return noise_type, float(noise_std)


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
