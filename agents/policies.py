"""Picklable policy factories: each worker of a benchmark builds its own policy from them.

A factory is called with no arguments and returns ``(policy, normalize_observation)``, the
policy having SB3's ``predict`` (see :mod:`mybot.agents.benchmark`); a learned residual policy
comes as its fast numpy path (:mod:`mybot.agents.learning.inference`).
"""

from __future__ import annotations

import hashlib
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mybot.agents.expert import DDPExpert, ExpertMode
from mybot.agents.shipped_files import read_files, write_files
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID
from mybot_env.model import CONTROL_DIM


class RunPolicy:
    """The policy of a policy directory, the one format of every learned policy: ``model.zip``,
    ``run.json`` and, on normalized observations, ``vecnormalize.pkl`` (what ``mybot train``
    and :func:`mybot.agents.learning.policy.save_policy` write).

    The factory carries those files' contents, so a worker that does not see ``run_dir`` (a
    node of a Ray cluster) builds the policy from a temporary copy.

    Raises ``ValueError`` (from :meth:`RunRecord.read`) if ``run_dir`` holds no run.json, or
    one that is not a run record, and if it holds no model.zip.
    """

    def __init__(self, run_dir: Path | str) -> None:
        from mybot.agents.training.artifacts import (  # SB3 only when needed
            MODEL_FILE,
            POLICY_LAYOUT,
            RUN_FILE,
            VECNORMALIZE_FILE,
            RunRecord,
        )

        self.run_dir = Path(run_dir)
        record = RunRecord.read(self.run_dir)
        if not (self.run_dir / MODEL_FILE).is_file():
            raise ValueError(f"{self.run_dir} has no {MODEL_FILE} ({POLICY_LAYOUT})")
        self.kwargs = dict(record.env_kwargs)
        self.files = read_files(self.run_dir, (RUN_FILE, MODEL_FILE, VECNORMALIZE_FILE))

    def env_kwargs(self) -> dict[str, Any]:
        """The ``gym.make`` keywords the policy was trained with."""
        return dict(self.kwargs)

    def digest(self) -> str:
        """SHA-256 over the run's files (names and contents): which policy this is, so that a
        store of its scores is not reused for another policy saved at the same path."""
        hasher = hashlib.sha256()
        for name in sorted(self.files):
            hasher.update(name.encode() + b"\0" + hashlib.sha256(self.files[name]).digest())
        return hasher.hexdigest()

    def __call__(self) -> tuple[Any, Callable[[np.ndarray], np.ndarray] | None]:
        """The policy and its observation normalization: a
        :class:`~mybot.agents.learning.inference.FastResidualPolicy` for a residual policy (its
        VecNormalize's ``normalize_obs`` beside it where the run has one), else the loaded
        :class:`~mybot.agents.training.loading.TrainedAgent` (which normalizes itself) and None."""
        from mybot.agents.learning.inference import FastResidualPolicy
        from mybot.agents.learning.policy import ResidualPolicy
        from mybot.agents.training.loading import load_trained

        with tempfile.TemporaryDirectory(prefix="mybot-run-") as copy:
            agent = load_trained(write_files(self.files, copy), device="cpu")
        if not isinstance(agent.model.policy, ResidualPolicy):
            return agent, None
        statistics = agent.vec_normalize
        return FastResidualPolicy(agent.model.policy), (
            None if statistics is None else statistics.normalize_obs
        )


class ExpertPolicy:
    """The DDP expert on the reach env, in one of its modes."""

    def __init__(self, mode: ExpertMode, env_kwargs: dict[str, Any] | None = None) -> None:
        self.mode = mode
        self.kwargs = dict(env_kwargs or {})

    def __call__(self) -> tuple[DDPExpert, None]:
        return DDPExpert(TASK_FAMILY_ENV_ID, mode=self.mode, env_kwargs=self.kwargs), None


class ZeroResidual:
    """A policy of the reference-residual env that always acts 0, so every torque rate is the
    reference's own u*_i (SB3's ``predict`` on one observation or a batch)."""

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        observation = np.asarray(observation)
        shape = (*observation.shape[:-1], CONTROL_DIM)
        return np.zeros(shape, dtype=np.float32), None


class ReferenceReplay:
    """The reference without any optimization (Sec. III): the computed-torque torque rates of
    eq. (9) replayed, as the zero action of the ``reference_residual`` env. The baseline that
    both the DDP and a learned policy have to beat."""

    label = "reference replay (no optimization)"

    def __call__(self) -> tuple[ZeroResidual, None]:
        return ZeroResidual(), None

    def env_kwargs(self) -> dict[str, Any]:
        """The env keywords it acts in: the reference-residual observation and action."""
        return {"reference_residual": True}
