"""What the DDP expert reads from MyBot observations, checked.

:class:`~mybot.agents.expert.DDPExpert` acts on observations of the MyBot envs alone
(:data:`mybot_env.envs.mybot_arm.OBSERVATION_LAYOUT`): the state x = obs[0:21] (:data:`STATE`),
the step index i = round(N obs[33]) (:func:`step_indices`) and the start and target poses
obs[34:46], which name the episode's reference. The functions here take one
observation (46,) or a VecEnv's batch (n, 46) and raise ``ValueError`` with what was wrong
for anything that is not such an observation of the expert's horizon N.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from mybot_env.envs.mybot_arm import OBSERVATION_DIM, OBSERVATION_LAYOUT
from mybot_env.model import STATE_DIM

PHASE_TOLERANCE = 1e-3
"""How far N * phase may be from an integer (in steps) before the observation is rejected;
loose enough for a float32 copy of the observation."""

STATE = slice(0, STATE_DIM)
"""The state x = [q, qdot, tau] (21,) in an observation."""
TASK = slice(OBSERVATION_LAYOUT["start_pose"].start, None)
"""What names the episode's task: obs[34:], [p0, pN] and whatever an env appends (the via
points of MyBotArmViaPoint-v0), see ``MyBotArmEnv.task_observation``."""
_PHASE = OBSERVATION_LAYOUT["phase"].start


def observation_batch(
    observation: ArrayLike, size: int = OBSERVATION_DIM
) -> tuple[np.ndarray, bool]:
    """``observation`` (size,) or (n, size) as a float batch (n, size), and whether it was one
    observation (n = 1); ``size`` is the env's observation size (46 but for envs that observe
    more of their task).

    Raises
    ------
    ValueError
        If it is not numeric, has another shape or holds NaN or inf.
    """
    try:
        batch = np.asarray(observation, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"observation must be numeric, shape ({size},) or (n, {size}), got {observation!r}"
        ) from error
    single = batch.ndim == 1
    if single:
        batch = batch[None]
    if batch.ndim != 2 or batch.shape[1] != size or len(batch) == 0:
        raise ValueError(
            f"observation must have shape ({size},) or (n, {size}) "
            f"with n >= 1 (a MyBot arm observation, see OBSERVATION_LAYOUT), got "
            f"{np.shape(observation)}"
        )
    if not np.all(np.isfinite(batch)):
        row, column = np.argwhere(~np.isfinite(batch))[0]
        raise ValueError(
            f"observation is not finite: row {row}, entry {column} is {batch[row, column]}"
        )
    return batch, single


def episode_starts(episode_start: ArrayLike | None, rows: int) -> np.ndarray:
    """SB3's ``episode_start`` flags as a bool array (rows,) (all False for None).

    Raises
    ------
    ValueError
        Unless there is one flag per observation row.
    """
    if episode_start is None:
        return np.zeros(rows, dtype=bool)
    starts = np.asarray(episode_start, dtype=bool).reshape(-1)
    if starts.shape != (rows,):
        raise ValueError(
            f"episode_start must hold one flag per observation row ({rows}), got shape "
            f"{np.shape(episode_start)}"
        )
    return starts


def step_indices(batch: np.ndarray, horizon: int) -> np.ndarray:
    """The step indices i = round(N phase) (n,) of a batch of observations, N = ``horizon``.

    Raises
    ------
    ValueError
        If a phase is not i/N, within :data:`PHASE_TOLERANCE` steps, for a step
        0 <= i < N: phase 1 (the final observation) or an env of another horizon.
    """
    scaled = batch[:, _PHASE] * horizon
    steps = np.rint(scaled)
    bad = (np.abs(scaled - steps) > PHASE_TOLERANCE) | (steps < 0) | (steps >= horizon)
    if bad.any():
        row = int(np.argmax(bad))
        raise ValueError(
            f"observation row {row} has phase {batch[row, _PHASE]!r}, which is not i/N for "
            f"a step 0 <= i < N = {horizon} of the expert's env (phase 1 is the "
            "episode's final observation, which takes no action; a different horizon "
            "means an env other than the expert's)"
        )
    return steps.astype(int)
