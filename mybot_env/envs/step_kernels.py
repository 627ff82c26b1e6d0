"""The compiled step of :class:`mybot_env.envs.MyBotArmEnv`: dynamics, observation and reward.

One compiled call validates and scales the action, takes the eq.-(7) terms of l_i at x_i, steps
MuJoCo (eqs. 15-16: ctrl = 0 through ``mj_step``'s RK4, then tau += u Ts), checks for divergence,
runs MuJoCo's forward kinematics of x_{i+1} (``mj_kinematics``, on the nominal model) and
observes all of the new state but its Euler angles; numpy's arctan2 then gives those (as
:func:`mybot_env.kinematics.rotation_to_euler` does, so that both agree to the last bit), and a
second call finishes the observation and adds l_N's terms on the last step.

A compiled call costs about a tenth of a microsecond per array it is given (numba unboxes each
one), so the kernels work on few arrays: :class:`MujocoViews` (views into ``MjData``), the
env's observation, one :data:`WORK` record (the episode's weights and the step's scratch, named
fields) and one :data:`TRACK` row per step (the reference and the via-point term).
:class:`StepKernels` holds them and calls the kernels' compiled entry points for their types,
skipping numba's per-call type dispatch. Where the bindings expose no struct addresses
(:func:`mybot_env.native_step.addresses_exposed`), :class:`PythonStepKernels` calls the same
compiled parts of a step around ``mujoco.mj_step`` and ``mujoco.mj_kinematics`` from Python.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import mujoco
import numba
import numpy as np

from mybot_env.arm_parameters import JOINT_RANGES
from mybot_env.cost import TrackingCost, pose_error_into, stage_terms, via_point_term
from mybot_env.envs.arguments import DIVERGENCE_JOINT_SPEED
from mybot_env.joint_range_cost import joint_range_term
from mybot_env.kinematics import _euler_arguments, linear_columns_into, pose_velocity_into
from mybot_env.model import CONTROL_DIM
from mybot_env.native_step import (
    MJ_KINEMATICS,
    MJ_STEP,
    addresses_exposed,
    call_native,
    struct_address,
)
from mybot_env.task import Task

WORK = np.dtype(
    [
        ("half_timestep", "f8"),  # Ts / 2
        ("pose_weight", "f8", 6),  # diagonals of W1, W2, W3 (eq. 7)
        ("velocity_weight", "f8", 6),
        ("torque_rate_weight", "f8", CONTROL_DIM),
        ("joint_range_weight", "f8"),  # Ts w / 2 of the joint-range term, 0 without one
        ("joint_lower", "f8", CONTROL_DIM),  # its thresholds
        ("joint_upper", "f8", CONTROL_DIM),
        ("action_scale", "f8", CONTROL_DIM),  # Nm/s of a unit action
        ("timestep", "f8"),  # Ts
        ("checked_speed", "f8"),  # squared joint speed from which the caller tests divergence
        ("frame", "f8", 12),  # pose [x, y, z, psi, theta, phi] and pose velocity of the state
        ("columns", "f8", (CONTROL_DIM, 3)),  # scratch: eq. (1)'s Jv_i
        ("euler_arguments", "f8", (2, 3)),  # arctan2's y and x rows for the Euler angles
        ("angles", "f8", 3),  # their arctan2
        ("torque_rate", "f8", CONTROL_DIM),  # u_i of the clipped action
        ("terms", "f8", 5),  # l_i's joint-range, pose, velocity, torque-rate, via-point terms
    ]
)
"""The record (one, in an array of shape (1,)) of the env's weights and step scratch."""

TRACK = np.dtype(
    [("pose", "f8", 6), ("velocity", "f8", 6), ("via_pose", "f8", 6), ("via_scale", "f8")]
)
"""One row per step i = 0..N: p*_i, pdot*_i, and the via pose and Ts/2 w_v of a via step
(zero elsewhere, :meth:`mybot_env.cost.ViaPointCost.per_step`)."""

ADVANCED, CHECK_DIVERGENCE, NOT_FINITE = 0, 1, 2
"""Outcomes of a step kernel: x_{i+1} observed; a joint speed near or past
``DIVERGENCE_JOINT_SPEED`` (``work.checked_speed``), or not finite, for the caller to judge
(nothing observed); a non-finite action (nothing done)."""

KERNEL_ACTION_DTYPES = ("float64", "float32")
"""Action dtypes :meth:`StepKernels.step` takes; the caller converts others."""

CHECKED_SPEED = (DIVERGENCE_JOINT_SPEED * (1.0 - 1e-9)) ** 2
"""``work.checked_speed``: a squared joint-velocity norm below this is below the divergence speed
whatever the rounding of the norm, so the caller's exact test (``math.hypot``) runs only from
it on."""


class MujocoViews(NamedTuple):
    """The ``MjData`` arrays the kernels read and write (views, stable for its lifetime)."""

    qpos: np.ndarray
    qvel: np.ndarray
    act: np.ndarray
    """(nu,) the torques tau."""
    ctrl: np.ndarray
    site_xpos: np.ndarray
    """(3,) of the end effector."""
    site_rotation: np.ndarray
    """(3, 3) of the end effector."""
    xaxis: np.ndarray
    """(nv, 3)."""
    xanchor: np.ndarray
    """(nv, 3)."""

    @classmethod
    def of(cls, data: mujoco.MjData, site_id: int) -> MujocoViews:
        """The views of ``data`` with the end effector ``site_id``."""
        return cls(
            data.qpos,
            data.qvel,
            data.act,
            data.ctrl,
            data.site_xpos[site_id],
            data.site_xmat[site_id].reshape(3, 3),
            data.xaxis,
            data.xanchor,
        )


class MujocoCalls(NamedTuple):
    """Addresses of ``mj_step`` and ``mj_kinematics`` and of the structs they run on."""

    step: int
    kinematics: int
    plant_model: int
    """The model that steps the data."""
    model: int
    """The nominal model, whose kinematics the observation reads."""
    data: int


@numba.njit(cache=True)
def _command(work, action):
    """u_i = clip(action, -1, 1) * scale into ``work.torque_rate``; whether it was clipped, or
    None (and nothing written) for a non-finite action."""
    w = work[0]
    clipped = False
    for a in action:
        if not np.isfinite(a):
            return None
        clipped = clipped or a > 1.0 or a < -1.0
    for j in range(len(action)):
        a = float(action[j])
        if clipped:
            a = min(max(a, -1.0), 1.0)
        w.torque_rate[j] = a * w.action_scale[j]
    return clipped


@numba.njit(cache=True)
def _observe_state(views, work, track, obs, i):
    """Everything of the observation at step i but the pose error (which needs the Euler angles
    the caller takes from ``work.euler_arguments``): x_i, the pose velocity J qdot (eq. 1, from
    MuJoCo's joint axes and anchors) and its error to the reference, the phase i / N; the
    position of ``work.frame``."""
    w = work[0]
    pose_velocity = w.frame[6:]
    linear_columns_into(views.site_xpos, views.xaxis, views.xanchor, w.columns)
    pose_velocity_into(views.qvel, views.xaxis, w.columns, pose_velocity)
    nq = views.qpos.shape[0]
    for j in range(nq):
        obs[j] = views.qpos[j]
        obs[nq + j] = views.qvel[j]
        obs[2 * nq + j] = views.act[j]
    reference = track[i]
    for k in range(6):
        obs[27 + k] = pose_velocity[k] - reference.velocity[k]
    obs[33] = i / (track.shape[0] - 1)
    for c in range(3):
        w.frame[c] = views.site_xpos[c]
    w.euler_arguments[:, :] = _euler_arguments(views.site_rotation)


@numba.njit(cache=True)
def _finish_observation(work, track, obs, i):
    """The pose error at step i from ``work.angles`` into the observation; |p_i - p*_i|."""
    w = work[0]
    pose = w.frame[:6]
    for c in range(3):
        pose[3 + c] = w.angles[c]
    pose_error_into(obs[21:27], pose, track[i].pose)
    return np.hypot(np.hypot(obs[21], obs[22]), obs[23])


@numba.njit(cache=True)
def _score(views, work, track, obs, i):
    """l_i's terms at x_i under ``work.torque_rate`` into ``work.terms``; ctrl = 0 (tau held
    over the step, :func:`mybot_env.dynamics.step`)."""
    w = work[0]
    previous = track[i]
    via = 0.0
    if previous.via_scale > 0.0:
        via = via_point_term(previous.via_scale, w.frame[:6], previous.via_pose, w.pose_weight)
    pose, velocity, torque = stage_terms(
        w.half_timestep,
        obs[21:27],
        obs[27:33],
        w.torque_rate,
        w.pose_weight,
        w.velocity_weight,
        w.torque_rate_weight,
    )
    nu = views.act.shape[0]
    w.terms[0] = joint_range_term(obs[:nu], w.joint_range_weight, w.joint_lower, w.joint_upper)
    w.terms[1], w.terms[2], w.terms[3], w.terms[4] = pose, velocity, torque, via
    views.ctrl[:] = 0.0


@numba.njit(cache=True)
def _integrate(views, work, applied):
    """After ``mj_step``: tau_{i+1} = tau_i + ``applied`` Ts (eq. 16); whether the squared joint
    speed is below ``work.checked_speed`` (False for a non-finite one)."""
    w = work[0]
    for j in range(views.act.shape[0]):
        views.act[j] += applied[j] * w.timestep
    speed = 0.0
    for v in views.qvel:
        speed += v * v
    return speed < w.checked_speed


@numba.njit(cache=True)
def _advance(calls, views, work, track, obs, applied, i):
    """Step i of the env under ``applied`` (the clipped u_i of ``work.torque_rate`` scored):
    :func:`_score`, the step (eqs. 15-16), then, unless the joint speed needs the caller's
    divergence test, x_{i+1}'s kinematics and :func:`_observe_state`."""
    _score(views, work, track, obs, i)
    call_native(calls.step, calls.plant_model, calls.data)
    if not _integrate(views, work, applied):
        return CHECK_DIVERGENCE
    call_native(calls.kinematics, calls.model, calls.data)
    _observe_state(views, work, track, obs, i + 1)
    return ADVANCED


@numba.njit(cache=True)
def step(calls, views, work, track, obs, action, i):
    """:func:`_command` of ``action``, then, for a finite one, :func:`_advance` under it: the
    outcome and whether the action was clipped."""
    clipped = _command(work, action)
    if clipped is None:
        return NOT_FINITE, False
    return _advance(calls, views, work, track, obs, work[0].torque_rate, i), clipped


@numba.njit(cache=True)
def advance(calls, views, work, track, obs, torque_rate, applied, i):
    """:func:`_advance` scoring ``torque_rate`` (the caller's validated u_i) under ``applied``."""
    work[0].torque_rate[:] = torque_rate
    return _advance(calls, views, work, track, obs, applied, i)


@numba.njit(cache=True)
def command_and_score(views, work, track, obs, action, i):
    """:func:`_command` of ``action``, then, for a finite one, :func:`_score`: whether the
    action was clipped, or None for a non-finite one (nothing done)."""
    clipped = _command(work, action)
    if clipped is None:
        return None
    _score(views, work, track, obs, i)
    return clipped


@numba.njit(cache=True)
def score(views, work, track, obs, torque_rate, i):
    """:func:`_score` of ``torque_rate`` (the caller's validated u_i)."""
    work[0].torque_rate[:] = torque_rate
    _score(views, work, track, obs, i)


@numba.njit(cache=True)
def integrate(views, work, applied):
    """:func:`_integrate` under ``applied``."""
    return _integrate(views, work, applied)


@numba.njit(cache=True)
def observe_state(views, work, track, obs, i):
    """:func:`_observe_state` of the state MuJoCo's kinematics hold, as step i."""
    _observe_state(views, work, track, obs, i)


@numba.njit(cache=True)
def finish_observation(work, track, obs, i):
    """:func:`_finish_observation` of step i."""
    return _finish_observation(work, track, obs, i)


@numba.njit(cache=True)
def finish(work, track, obs, i):
    """:func:`_finish_observation` of step i; then l_{i-1}'s terms (with l_N's added where
    i = N) and the position error: (pose, velocity, torque rate, joint range, via point,
    |p_i - p*_i|)."""
    position_error = _finish_observation(work, track, obs, i)
    w = work[0]
    joint_range, pose, velocity, torque, via = w.terms
    if i == track.shape[0] - 1:
        terminal_pose, terminal_velocity, _ = stage_terms(
            w.half_timestep,
            obs[21:27],
            obs[27:33],
            w.torque_rate[:0],
            w.pose_weight,
            w.velocity_weight,
            w.torque_rate_weight,
        )
        pose += terminal_pose
        velocity += terminal_velocity
        joint_range += joint_range_term(
            obs[: w.torque_rate.shape[0]], w.joint_range_weight, w.joint_lower, w.joint_upper
        )
    return pose, velocity, torque, joint_range, via, position_error


_ACTION_TYPES = {"float64": numba.float64[:], "float32": numba.float32[:]}
"""numba's array type of each of :data:`KERNEL_ACTION_DTYPES`."""


@functools.cache
def _entry_points(*types: numba.types.Type) -> dict[str, object]:
    """The kernels every :class:`StepKernels` calls, compiled (or loaded from numba's cache)
    for views, work, track and obs of ``types``."""
    views, work, track, obs = types
    i = numba.int64
    return {
        "observe_state": observe_state.compile((views, work, track, obs, i)),
        "finish_observation": finish_observation.compile((work, track, obs, i)),
        "finish": finish.compile((work, track, obs, i)),
    }


@functools.cache
def _native_entry_points(*types: numba.types.Type) -> dict[str, object]:
    """The compiled steps that call MuJoCo by address, for calls, views, work, track and obs
    of ``types``: ``step`` for each action dtype, and ``advance``."""
    calls, views, work, track, obs = types
    vector, i = numba.float64[:], numba.int64
    return {
        **{
            f"step_{dtype}": step.compile((calls, views, work, track, obs, action, i))
            for dtype, action in _ACTION_TYPES.items()
        },
        "advance": advance.compile((calls, views, work, track, obs, vector, vector, i)),
    }


@functools.cache
def _python_entry_points(*types: numba.types.Type) -> dict[str, object]:
    """The compiled parts of a step around MuJoCo's Python calls, for views, work, track and
    obs of ``types``: ``command_and_score`` for each action dtype, ``score`` and
    ``integrate``."""
    views, work, track, obs = types
    vector, i = numba.float64[:], numba.int64
    return {
        **{
            f"command_and_score_{dtype}": command_and_score.compile(
                (views, work, track, obs, action, i)
            )
            for dtype, action in _ACTION_TYPES.items()
        },
        "score": score.compile((views, work, track, obs, vector, i)),
        "integrate": integrate.compile((views, work, vector)),
    }


class StepKernels:
    """The compiled step on one env's arrays: its ``MjData`` views and observation, the
    :data:`WORK` record it owns and the :data:`TRACK` of the episode (:meth:`install`).

    The entry points skip numba's type dispatch and convert their arguments by the compiled
    signature: ``i`` an int, actions and torque rates 1-D float arrays of length nu. Build it
    with :meth:`of`, which picks :class:`PythonStepKernels` for bindings that expose no
    struct addresses.
    """

    @classmethod
    def of(cls, data: mujoco.MjData, site_id: int, obs: np.ndarray) -> StepKernels:
        """The kernels on ``data``'s views (end effector ``site_id``) and ``obs``: compiled
        calls of MuJoCo by address where these bindings expose the struct addresses, else
        :class:`PythonStepKernels` (after one :class:`~mybot_env.native_step.PythonStepWarning`
        per process)."""
        kind = StepKernels if addresses_exposed(data) else PythonStepKernels
        return kind(MujocoViews.of(data, site_id), obs)

    def __init__(self, views: MujocoViews, obs: np.ndarray) -> None:
        self.views, self.obs = views, obs
        self.work = np.zeros(1, WORK)
        record = self.work[0]
        record["checked_speed"] = CHECKED_SPEED
        self.frame: np.ndarray = record["frame"]
        """(12,) view: pose and pose velocity of the observed state."""
        self.torque_rate: np.ndarray = record["torque_rate"]
        """(nu,) view: the clipped torque rate of the last step."""
        self._terms = record["terms"]
        arguments = record["euler_arguments"]
        self._arctan2_arguments = (arguments[0], arguments[1], record["angles"])
        self.track = np.zeros(1, TRACK)
        types = tuple(numba.typeof(group) for group in (views, self.work, self.track, obs))
        entry_points = _entry_points(*types)
        self._observe_state = entry_points["observe_state"]
        self._finish_observation = entry_points["finish_observation"]
        self._finish = entry_points["finish"]
        self._compile_steps(types)

    def _compile_steps(self, types: tuple[numba.types.Type, ...]) -> None:
        """The entry points of :meth:`step` and :meth:`advance` for views, work, track and obs
        of ``types``."""
        self.calls = MujocoCalls(MJ_STEP, MJ_KINEMATICS, 0, 0, 0)
        entry_points = _native_entry_points(numba.typeof(self.calls), *types)
        self._step_for = {
            np.dtype(dtype): entry_points[f"step_{dtype}"] for dtype in KERNEL_ACTION_DTYPES
        }
        self._advance = entry_points["advance"]

    def bind(self, plant_model: mujoco.MjModel, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Step ``data`` with ``plant_model`` and observe it on ``model`` (the caller keeps all
        three alive while the kernels run)."""
        self.calls = MujocoCalls(
            MJ_STEP,
            MJ_KINEMATICS,
            struct_address(plant_model),
            struct_address(model),
            struct_address(data),
        )

    def install(self, cost: TrackingCost, task: Task, action_scale: np.ndarray) -> None:
        """Track ``cost``'s reference, via points and joint-range term, with ``task``'s
        weights, and scale actions by ``action_scale``."""
        horizon = cost.horizon
        track = np.zeros(horizon + 1, TRACK)
        track["pose"], track["velocity"] = cost.reference_poses, cost.reference_pose_velocities
        if cost.via_points is not None:
            track["via_pose"], track["via_scale"] = cost.via_points.per_step(horizon)
        record, weights, barrier = self.work[0], task.weights, cost.joint_range
        record["half_timestep"] = 0.5 * cost.timestep
        record["pose_weight"] = weights.pose
        record["velocity_weight"] = weights.velocity
        record["torque_rate_weight"] = weights.torque_rate
        if barrier is None:  # Ts w / 2 = 0: the term vanishes
            record["joint_range_weight"] = 0.0
            record["joint_lower"], record["joint_upper"] = JOINT_RANGES[:, 0], JOINT_RANGES[:, 1]
        else:
            record["joint_range_weight"] = barrier.half_ts_weight
            record["joint_lower"], record["joint_upper"] = barrier.lower, barrier.upper
        record["action_scale"] = action_scale
        record["timestep"] = task.timestep
        self.track = track

    def step(self, action: np.ndarray, i: int) -> tuple[int, bool]:
        """Step i under ``action`` (float32 or float64, (nu,)): the outcome (:data:`ADVANCED`,
        :data:`CHECK_DIVERGENCE`, :data:`NOT_FINITE`) and whether the action was clipped."""
        return self._step_for[action.dtype](
            self.calls, self.views, self.work, self.track, self.obs, action, i
        )

    def advance(self, torque_rate: np.ndarray, applied: np.ndarray, i: int) -> int:
        """Step i scoring ``torque_rate`` under ``applied``: :data:`ADVANCED` or
        :data:`CHECK_DIVERGENCE`."""
        return self._advance(
            self.calls, self.views, self.work, self.track, self.obs, torque_rate, applied, i
        )

    def observe_state(self, i: int) -> None:
        """Observe the state MuJoCo's kinematics hold as step i, all but the pose error."""
        self._observe_state(self.views, self.work, self.track, self.obs, i)

    def observe(self, i: int) -> float:
        """Observe the state MuJoCo's kinematics hold as step i; |p_i - p*_i|."""
        self.observe_state(i)
        self._euler_angles()
        return self._finish_observation(self.work, self.track, self.obs, i)

    def finish(self, i: int) -> tuple[float, float, float, float, float, float]:
        """The Euler angles, then :func:`finish` of step i."""
        self._euler_angles()
        return self._finish(self.work, self.track, self.obs, i)

    def joint_range_term(self) -> float:
        """l_i's joint-range term of the last step, at x_i."""
        return float(self._terms[0])

    def _euler_angles(self) -> None:
        """Z-Y-X Euler angles of the site from ``work.euler_arguments``, numpy's arctan2 as in
        :func:`mybot_env.kinematics.rotation_to_euler`."""
        np.arctan2(*self._arctan2_arguments)  # y, x and out


class PythonStepKernels(StepKernels):
    """:class:`StepKernels` for bindings that expose no struct addresses: the compiled parts of
    a step (:func:`command_and_score` or :func:`score`, :func:`integrate`,
    :func:`observe_state`) around ``mujoco.mj_step`` and ``mujoco.mj_kinematics`` called from
    Python. The C functions and the arithmetic are the compiled step's, so are the numbers."""

    def _compile_steps(self, types: tuple[numba.types.Type, ...]) -> None:
        entry_points = _python_entry_points(*types)
        self._command_and_score_for = {
            np.dtype(dtype): entry_points[f"command_and_score_{dtype}"]
            for dtype in KERNEL_ACTION_DTYPES
        }
        self._score = entry_points["score"]
        self._integrate = entry_points["integrate"]
        self._structs: tuple[mujoco.MjModel, mujoco.MjModel, mujoco.MjData] | None = None

    def bind(self, plant_model: mujoco.MjModel, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self._structs = (plant_model, model, data)

    def step(self, action: np.ndarray, i: int) -> tuple[int, bool]:
        clipped = self._command_and_score_for[action.dtype](
            self.views, self.work, self.track, self.obs, action, i
        )
        if clipped is None:
            return NOT_FINITE, False
        return self._step_from_python(self.torque_rate, i), clipped

    def advance(self, torque_rate: np.ndarray, applied: np.ndarray, i: int) -> int:
        self._score(self.views, self.work, self.track, self.obs, torque_rate, i)
        return self._step_from_python(applied, i)

    def _step_from_python(self, applied: np.ndarray, i: int) -> int:
        """The scored step i under ``applied``, as :func:`_advance` after its :func:`_score`."""
        plant_model, model, data = self._structs
        mujoco.mj_step(plant_model, data)
        if not self._integrate(self.views, self.work, applied):
            return CHECK_DIVERGENCE
        mujoco.mj_kinematics(model, data)
        self._observe_state(self.views, self.work, self.track, self.obs, i + 1)
        return ADVANCED
