"""Loading trained agents for inference, with their observation normalization.

:func:`load_trained` loads the agent of a ``mybot train`` run directory (final model or latest
checkpoint); :func:`load_agent` loads any SB3 model zip (or a directory holding ``model.zip``)
with optional VecNormalize statistics, which is what ``mybot evaluate --model`` does.

Only load files you trust: the zip and .pkl files are unpickled (:mod:`.artifacts`).
"""

from __future__ import annotations

import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

import mybot_env  # noqa: F401  (registers the env ids)
from mybot.agents.algorithms import algorithm_class
from mybot.agents.training.artifacts import (
    MODEL_FILE,
    POLICY_LAYOUT,
    RUN_FILE,
    VECNORMALIZE_FILE,
    RunRecord,
    latest_checkpoint,
)
from mybot.agents.training.hyperparameters import validate_hyperparameters


@dataclass
class TrainedAgent:
    """A trained agent with its observation normalization: ``predict`` takes raw observations.

    Attributes
    ----------
    model : BaseAlgorithm
    vec_normalize : VecNormalize or None
        Loaded statistics, with ``training=False`` and ``norm_reward=False``.
    run : RunRecord or None
        The run's record when loaded from a run directory.
    model_path, vecnormalize_path : Path or None
        The files it was loaded from.
    """

    model: BaseAlgorithm
    vec_normalize: VecNormalize | None
    run: RunRecord | None = None
    model_path: Path | None = None
    vecnormalize_path: Path | None = None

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

    Raises
    ------
    ValueError
        If ``out`` holds no run, or (without ``checkpoint``) the run has not finished, or its
        run.json or model.zip is corrupted.
    """
    out = Path(out)
    run = RunRecord.read(out)
    directory = latest_checkpoint(out) if checkpoint else out
    if not (directory / MODEL_FILE).is_file():
        raise ValueError(
            f"{out} has no final {MODEL_FILE} (run status: {run.status!r}; {POLICY_LAYOUT}); "
            "load its latest checkpoint with load_trained(out, checkpoint=True) or resume it"
        )
    hyper = validate_hyperparameters(run.algo, run.hyperparameters, str(out / RUN_FILE))
    statistics = directory / VECNORMALIZE_FILE
    agent = load_agent(
        directory / MODEL_FILE,
        run.algo,
        statistics if statistics.is_file() else None,
        run.env_id,
        hyper.env_kwargs,
        device,
    )
    agent.run = run
    return agent


def load_agent(
    model: Path,
    algo: str,
    vecnormalize: Path | None = None,
    env_id: str = "mybot_env:MyBotArm-v0",
    env_kwargs: dict[str, Any] | None = None,
    device: str = "auto",
    find_vecnormalize: bool = True,
) -> TrainedAgent:
    """Load the SB3 ``algo`` model in ``model`` (a .zip, or a directory holding model.zip).

    ``vecnormalize`` gives its VecNormalize statistics; without it (and with
    ``find_vecnormalize``) a ``vecnormalize.pkl`` beside the model is used when present.
    ``env_id`` and ``env_kwargs`` build the env the statistics are attached to.

    Raises
    ------
    ValueError
        For an unknown algorithm, a missing model or statistics file, or a model file SB3
        cannot load.
    """
    cls = algorithm_class(algo)
    model = Path(model)
    path = model / MODEL_FILE if model.is_dir() else model
    if not path.is_file():
        raise ValueError(f"there is no model file {path}")
    if vecnormalize is None and find_vecnormalize and (path.parent / VECNORMALIZE_FILE).is_file():
        vecnormalize = path.parent / VECNORMALIZE_FILE
    elif vecnormalize is not None and not Path(vecnormalize).is_file():
        raise ValueError(f"VecNormalize statistics {vecnormalize} is not a file")
    try:
        loaded = cls.load(path, device=device)
    except (
        OSError,
        EOFError,
        KeyError,
        RuntimeError,
        TypeError,
        ValueError,
        AttributeError,
        zipfile.BadZipFile,
        pickle.UnpicklingError,
    ) as error:
        raise ValueError(
            f"{path} is not a loadable SB3 {cls.__name__} model ({POLICY_LAYOUT}): {error}"
        ) from error
    agent = TrainedAgent(loaded, None, model_path=path)
    if vecnormalize is not None:
        venv = make_vec_env(env_id, n_envs=1, env_kwargs=env_kwargs or {})
        agent.vec_normalize = VecNormalize.load(str(vecnormalize), venv)
        agent.vec_normalize.training = False
        agent.vec_normalize.norm_reward = False
        agent.vecnormalize_path = Path(vecnormalize)
    return agent
