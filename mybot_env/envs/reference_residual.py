"""Residual actions on top of the reference's own feedforward: the ``reference_residual`` keyword.

``gym.make("mybot_env:MyBotArmReach-v0", reference_residual=True)`` (or ``MyBotArm-v0``) wraps
the env in :class:`ReferenceResidual`. The reference of Sec. III is a feedforward torque-rate
sequence u*_i that, replayed, drives the arm along x*_i exactly (computed torque, eq. 5, then
u*_i = (tau*_{i+1} - tau*_i) / Ts). A policy on the wrapped env acts on top of it:

    u_i = u*_i + residual_scale * a_i,        a_i in [-1, 1]^7,

and observes, after the env's 46 entries, the joint-space error to the reference and the
reference's own feedforward:

| Num   | Observation                                     | Unit              |
|-------|-------------------------------------------------|-------------------|
| 0-45  | the env's observation (``OBSERVATION_LAYOUT``)   |                   |
| 46-66 | x_i - x*_i = [q - q*, qdot - qdot*, tau - tau*]  | rad, rad/s, Nm    |
| 67-73 | u*_i, the reference's torque rate at step i      | Nm/s              |

Both are functions of (p0, pN, i) and the state, which the env already observes, so the
observation stays Markov; they are taken from the observed state obs[0:21], so a perturbed
plant's observation noise (:mod:`mybot_env.envs.perturbed_plant`) reaches them too. With
``joint_range_observation=True`` it also observes how far each joint lies from the task's
joint-range thresholds (:mod:`mybot_env.joint_range_cost`), where the cost's barrier starts:

| Num   | Observation                                     | Unit              |
|-------|-------------------------------------------------|-------------------|
| 74-80 | q - lower (negative past the lower threshold)   | rad               |
| 81-87 | upper - q (negative past the upper threshold)   | rad               |

The thresholds are the ranges less the task's margin, or the start posture where that lies
inside the margin, so they depend on the task; a learner would otherwise have to infer them,
to a fraction of the barrier's onset width, from the poses. An optimum that rides along a
threshold keeps it within a few mrad, and one a learner overshoots costs it many times J.

The task, the reward (eq. 7 on the applied u_i), ``info`` and the
episode end are the env's own: minus the return is still the J of the applied torque rates, and
a zero action replays the reference. The default envs (no keyword) are unchanged.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numba
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike

from mybot_env.envs.arguments import OBSERVATION_DIM
from mybot_env.envs.mybot_arm import MyBotArmEnv
from mybot_env.envs.mybot_reach import MyBotArmReachEnv, MyBotArmReachPortableEnv
from mybot_env.model import CONTROL_DIM

DEFAULT_RESIDUAL_SCALE = 8.0
"""Nm/s of a unit residual action: above the largest gap between the DDP optimum's and the
reference's torque rates on the reach family (a power of two keeps the scaling exact)."""

STATE_ERROR = slice(OBSERVATION_DIM, OBSERVATION_DIM + 21)
"""Observation slice of x_i - x*_i."""
REFERENCE_TORQUE_RATE = slice(STATE_ERROR.stop, STATE_ERROR.stop + CONTROL_DIM)
"""Observation slice of u*_i."""
RESIDUAL_OBSERVATION_DIM = REFERENCE_TORQUE_RATE.stop
"""Observations of the wrapped env by default."""
JOINT_RANGE_DISTANCES = slice(RESIDUAL_OBSERVATION_DIM, RESIDUAL_OBSERVATION_DIM + 2 * CONTROL_DIM)
"""Observation slice of [q - lower, upper - q] with ``joint_range_observation=True``."""


def residual_observation_dim(joint_range_observation: bool = False) -> int:
    """The wrapped env's observation size, with or without the joint-range distances."""
    return JOINT_RANGE_DISTANCES.stop if joint_range_observation else RESIDUAL_OBSERVATION_DIM


@numba.njit(cache=True)
def arm_action_into(out, residual, reference_actions, i, residual_scale, action_scale):
    """(u*_i + residual_scale * clip(residual, -1, 1)) / action_scale into ``out`` (u*_i = 0
    from i = N on); False, with ``out`` untouched, for a non-finite residual."""
    for r in residual:
        if not np.isfinite(r):
            return False
    reference = i < reference_actions.shape[0]
    for j in range(len(residual)):
        r = min(max(float(residual[j]), -1.0), 1.0)
        u = reference_actions[i, j] if reference else 0.0
        out[j] = (u + residual_scale * r) / action_scale[j]
    return True


@numba.njit(cache=True)
def extended_observation_into(out, observation, states, reference_actions, i, lower, upper):
    """The arm's ``observation``, x_i - x*_i (x*_N from i = N on), u*_i (0 from i = N on) and,
    where ``lower`` and ``upper`` are not empty, [q - lower, upper - q], into ``out``."""
    size, nx, nu = len(observation), states.shape[1], reference_actions.shape[1]
    out[:size] = observation
    k = min(i, states.shape[0] - 1)
    for j in range(nx):
        out[size + j] = observation[j] - states[k, j]
    reference = i < reference_actions.shape[0]
    for j in range(nu):
        out[size + nx + j] = reference_actions[i, j] if reference else 0.0
    start = size + nx + nu
    for j in range(len(lower)):
        q = observation[j]
        out[start + j] = q - lower[j]
        out[start + len(lower) + j] = upper[j] - q


@functools.cache
def _entry_points() -> dict[str, Any]:
    """:func:`arm_action_into` for float64 and float32 residuals and
    :func:`extended_observation_into`, compiled (or loaded from numba's cache), called without
    numba's per-call type dispatch (and kept off the wrapper, which pickles)."""
    vector, matrix, i = numba.float64[:], numba.float64[:, :], numba.int64
    action = {
        np.dtype(dtype): arm_action_into.compile(
            (vector, residual, matrix, i, numba.float64, vector)
        )
        for dtype, residual in (("float64", vector), ("float32", numba.float32[:]))
    }
    observation = extended_observation_into.compile(
        (vector, vector, matrix, matrix, i, vector, vector)
    )
    return {"action": action, "observation": observation}


_NO_BARRIER = np.empty(0)


class ReferenceResidual(gym.Wrapper):
    """A MyBot env whose actions are residual torque rates on the reference's (module docstring).

    Parameters
    ----------
    env : MyBotArmEnv
        The arm env (paper task or reaches), not yet wrapped.
    residual_scale : float
        Nm/s of a unit action (> 0).
    joint_range_observation : bool
        Append the joints' distances to the joint-range thresholds (module docstring).

    Raises
    ------
    TypeError
        If ``env`` is not a :class:`MyBotArmEnv` with the default 46 observations.
    ValueError
        For a non-positive or non-finite ``residual_scale``, ``joint_range_observation`` on a
        task without a joint-range term, or an action of the wrong shape or with non-finite
        entries.
    """

    def __init__(
        self,
        env: MyBotArmEnv,
        residual_scale: float = DEFAULT_RESIDUAL_SCALE,
        joint_range_observation: bool = False,
    ) -> None:
        if not isinstance(env, MyBotArmEnv) or env.observation_space.shape != (OBSERVATION_DIM,):
            raise TypeError(
                "ReferenceResidual wraps a MyBotArmEnv or MyBotArmReachEnv (not yet wrapped, "
                f"{OBSERVATION_DIM} observations), got {type(env).__name__}"
            )
        scale = float(residual_scale)
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(
                f"residual_scale must be a positive number (Nm/s), got {residual_scale!r}"
            )
        if not isinstance(joint_range_observation, bool):
            raise ValueError(
                f"joint_range_observation must be True or False, got {joint_range_observation!r}"
            )
        if joint_range_observation and env.cost.joint_range is None:
            raise ValueError(
                "joint_range_observation=True needs a task with a joint-range term "
                "(joint_range_weight > 0); this task has none"
            )
        super().__init__(env)
        self.residual_scale = scale
        self.joint_range_observation = joint_range_observation
        self.action_space = spaces.Box(-1.0, 1.0, (CONTROL_DIM,), np.float32)
        self._observation_size = residual_observation_dim(joint_range_observation)
        self.observation_space = spaces.Box(-np.inf, np.inf, (self._observation_size,), np.float64)

    @property
    def arm(self) -> MyBotArmEnv:
        """The wrapped arm env."""
        return self.env  # type: ignore[return-value]

    def reference_torque_rate(self) -> np.ndarray:
        """u*_i of the current step (zero once the episode's N steps are done)."""
        arm = self.arm
        i = arm.step_index
        actions = arm.reference.actions
        return actions[i].copy() if i < len(actions) else np.zeros(CONTROL_DIM)

    def action(self, action: ArrayLike) -> np.ndarray:
        """The arm env's action (float64, unclipped) of a residual action."""
        residual, arm_action_for = action, _entry_points()["action"]
        arm_action = arm_action_for.get(getattr(residual, "dtype", None))
        if type(residual) is not np.ndarray or arm_action is None:
            residual = np.asarray(action, dtype=float)
            arm_action = arm_action_for[residual.dtype]
        arm = self.env
        out = np.empty(CONTROL_DIM)
        if residual.shape != (CONTROL_DIM,) or not arm_action(
            out,
            residual,
            arm.reference.actions,
            arm.step_index,
            self.residual_scale,
            arm.action_scale,
        ):
            raise ValueError(
                f"action must be {CONTROL_DIM} finite numbers (residual torque rates in units of "
                f"residual_scale = {self.residual_scale} Nm/s), got {action!r}"
            )
        return out

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """The arm's observation with x_i - x*_i and u*_i (and the joint-range distances)
        appended."""
        arm = self.env
        reference = arm.reference
        # the task's thresholds are drawn at reset, so they are read each step
        barrier = arm.cost.joint_range if self.joint_range_observation else None
        out = np.empty(self._observation_size)
        _entry_points()["observation"](
            out,
            observation,  # the observed x_i in its first 21 entries
            reference.states,
            reference.actions,
            arm.step_index,
            _NO_BARRIER if barrier is None else barrier.lower,
            _NO_BARRIER if barrier is None else barrier.upper,
        )
        return out

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        observation, info = self.env.reset(seed=seed, options=options)
        return self.observation(observation), info

    def step(self, action: ArrayLike) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(self.action(action))
        return self.observation(observation), reward, terminated, truncated, info


def _factory(env_class: type[MyBotArmEnv]):
    def make(
        reference_residual: bool = False,
        residual_scale: float = DEFAULT_RESIDUAL_SCALE,
        joint_range_observation: bool = False,
        **kwargs: Any,
    ) -> gym.Env:
        if not isinstance(reference_residual, bool):
            raise ValueError(
                f"reference_residual must be True or False, got {reference_residual!r}"
            )
        if not reference_residual and (
            residual_scale != DEFAULT_RESIDUAL_SCALE or joint_range_observation is not False
        ):
            raise ValueError(
                "residual_scale and joint_range_observation apply only with "
                "reference_residual=True; pass reference_residual=True with them"
            )
        env = env_class(**kwargs)
        if not reference_residual:
            return env
        return ReferenceResidual(env, residual_scale, joint_range_observation)

    make.__name__ = make.__qualname__ = f"make_{env_class.__name__}"
    make.__doc__ = (
        f"A :class:`{env_class.__name__}`; with ``reference_residual=True`` wrapped in "
        ":class:`ReferenceResidual` (``residual_scale`` Nm/s per unit action; "
        "``joint_range_observation=True`` observes the joint-range distances too)."
    )
    make.metadata = env_class.metadata  # type: ignore[attr-defined]  (read by gym.make)
    return make


make_paper_env = _factory(MyBotArmEnv)
"""Entry point of ``MyBotArm-v0``."""
make_reach_env = _factory(MyBotArmReachEnv)
"""Entry point of ``MyBotArmReach-v0``."""
make_portable_reach_env = _factory(MyBotArmReachPortableEnv)
"""Entry point of ``MyBotArmReach-v1``."""
