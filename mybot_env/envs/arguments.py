"""The environment's constants and the checks of its arguments, states and actions.

:class:`mybot_env.envs.MyBotArmEnv` re-exports the constants; its constructor, ``set_state`` and
``step`` call the checks, which raise ``ValueError`` (or ``RuntimeError`` for a missing display)
with what was wrong and what to pass instead, and return the validated values.
"""

from __future__ import annotations

import math
import os
from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike

from mybot_env.arm_parameters import JOINT_NAMES
from mybot_env.model import CONTROL_DIM
from mybot_env.task import CostWeights, Task

DEFAULT_ACTION_SCALE = 64.0
"""Torque rate (Nm/s) of a unit action. A power of two, so that ``a = u / scale`` and
``u = a * scale`` round-trip exactly in binary floating point (for |u| > 1e-305 Nm/s, where
u / 64 is not subnormal): the DDP's torque rates pass through
:meth:`MyBotArmEnv.action_from_torque_rate` and ``step`` bit for bit. The paper task's
reference needs at most 5.1 Nm/s (SHY), an action of 0.08: a 12x margin for optimized controls."""

DIVERGENCE_JOINT_SPEED = 1e3
"""Joint-velocity norm (rad/s) above which the simulation counts as diverged. Joint limits keep
the arm far below it (under 160 rad/s even at about 80x the default action bound)."""

OBSERVATION_LAYOUT: dict[str, slice] = {
    "qpos": slice(0, 7),
    "qvel": slice(7, 14),
    "torque": slice(14, 21),
    "pose_error": slice(21, 27),
    "pose_velocity_error": slice(27, 33),
    "phase": slice(33, 34),
    "start_pose": slice(34, 40),
    "target_pose": slice(40, 46),
}
"""Where each part of the observation lies (see :class:`MyBotArmEnv`)."""
OBSERVATION_DIM = 46


def check_display() -> None:
    """Fail with a clear error, before GLFW can abort the process, where no window can open."""
    display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    if not display:
        raise RuntimeError(
            'render_mode="human" needs a display, but neither DISPLAY nor WAYLAND_DISPLAY is '
            'set. Use render_mode="rgb_array" on a headless machine (offscreen, MUJOCO_GL=egl '
            "or osmesa)."
        )
    import glfw

    if not glfw.init():
        raise RuntimeError(
            f'render_mode="human": GLFW cannot open the display {display!r}. Check that the '
            'display server runs, or use render_mode="rgb_array".'
        )


def diagonal(value: ArrayLike, size: int, name: str) -> np.ndarray:
    """``value`` (a number or ``size`` numbers) as a diagonal (size,); ``name`` for the error."""
    try:
        return np.broadcast_to(np.asarray(value, dtype=float), (size,)).copy()
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a number or {size} numbers, got {value!r}") from error


def validated_action_scale(action_scale: ArrayLike) -> np.ndarray:
    """``action_scale`` (a number or 7 numbers) as the torque rates (7,) in Nm/s of a unit
    action.

    Raises
    ------
    ValueError
        Unless it is 1 or 7 positive, finite numbers.
    """
    scale = diagonal(action_scale, CONTROL_DIM, "action_scale")
    if not np.all(scale > 0) or not np.all(np.isfinite(scale)):
        raise ValueError(f"action_scale must be positive and finite, got {action_scale!r}")
    return scale


def validated_noise_scale(reset_noise_scale: float) -> float:
    """``reset_noise_scale`` as a float; ValueError unless it is >= 0."""
    if not reset_noise_scale >= 0:
        raise ValueError(f"reset_noise_scale must be >= 0, got {reset_noise_scale!r}")
    return float(reset_noise_scale)


def prepare_rendering(render_mode: str | None, render_modes: list[str]) -> None:
    """Check ``render_mode`` against ``render_modes`` and the machine for it.

    ``"human"`` needs a display (:func:`check_display`). An offscreen mode on a machine with no
    display and no ``MUJOCO_GL`` set gets ``MUJOCO_GL=egl``, where GLFW would fail.

    Raises
    ------
    ValueError
        If ``render_mode`` is neither None nor one of ``render_modes``.
    RuntimeError
        From :func:`check_display`.
    """
    if render_mode is not None and render_mode not in render_modes:
        raise ValueError(f"render_mode must be None or one of {render_modes}, got {render_mode!r}")
    if render_mode == "human":
        check_display()
    elif render_mode is not None and not (
        os.environ.get("MUJOCO_GL")
        or os.environ.get("DISPLAY")
        or os.environ.get("WAYLAND_DISPLAY")
    ):
        os.environ["MUJOCO_GL"] = "egl"  # headless: GLFW would fail, EGL renders offscreen


def validated_state_part(value: ArrayLike, size: int, name: str) -> np.ndarray:
    """One part of a state to set (``name``: qpos, qvel or act) as a float array (size,).

    Raises
    ------
    ValueError
        If it does not have shape (size,) or is not finite.
    """
    array = np.asarray(value, dtype=float)
    if array.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array!r}")
    return array


def validated_torque_rate(action: ArrayLike, scale: np.ndarray) -> tuple[np.ndarray, bool]:
    """The torque rate u = clip(action, -1, 1) * ``scale`` (7,) of an action, and whether it
    was clipped.

    Raises
    ------
    ValueError
        If ``action`` is not a finite real array of shape (7,).
    """
    if type(action) is not np.ndarray:
        try:
            action = np.asarray(action)
        except (TypeError, ValueError) as error:
            raise ValueError(
                f"action must be a numeric array of shape ({CONTROL_DIM},), got {action!r}"
            ) from error
    if action.dtype.kind not in "fiu":
        raise ValueError(
            f"action must hold real numbers (a float or integer dtype), got dtype "
            f"{action.dtype}: {action!r}"
        )
    if action.shape != (CONTROL_DIM,):
        raise ValueError(
            f"action must have shape ({CONTROL_DIM},), one torque rate per joint "
            f"{JOINT_NAMES}, got shape {action.shape}"
        )
    values = action.tolist()
    # A Python float sum is inf or NaN if any entry is; a finite overflow is rechecked.
    if not math.isfinite(sum(values)) and not np.all(np.isfinite(action)):
        raise ValueError(f"action must be finite, got {action!r}")
    clipped = max(values) > 1.0 or min(values) < -1.0
    if clipped:
        action = np.clip(action, -1.0, 1.0)
    return action * scale, clipped


def configured_task(
    task: Task | None,
    horizon: int | None,
    timestep: float | None,
    pose_weight: ArrayLike | None,
    velocity_weight: ArrayLike | None,
    torque_rate_weight: ArrayLike | None,
) -> Task:
    """``task`` (default :meth:`Task.paper`) with the given N, Ts and weight diagonals (each
    None: the task's own).

    Raises
    ------
    ValueError
        If ``task`` is not a :class:`Task` or a weight has the wrong size.
    """
    task = Task.paper() if task is None else task
    if not isinstance(task, Task):
        raise ValueError(f"task must be a mybot_env.Task, got {type(task).__name__}")
    weights = task.weights
    weights = CostWeights(
        pose=weights.pose if pose_weight is None else diagonal(pose_weight, 6, "pose_weight"),
        velocity=weights.velocity
        if velocity_weight is None
        else diagonal(velocity_weight, 6, "velocity_weight"),
        torque_rate=weights.torque_rate
        if torque_rate_weight is None
        else diagonal(torque_rate_weight, CONTROL_DIM, "torque_rate_weight"),
    )
    return replace(
        task,
        horizon=task.horizon if horizon is None else horizon,
        timestep=task.timestep if timestep is None else timestep,
        weights=weights,
    )
