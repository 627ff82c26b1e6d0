"""The paper's task as a Gymnasium MuJoCo environment: torque-rate actions, eq. (7) as reward.

One source of truth: the environment steps with :func:`mybot_env.dynamics.step` (eqs. 15-16)
and scores with :class:`mybot_env.cost.TrackingCost` (eq. 7), the very functions the DDP expert
optimizes, so minus an episode's return is the DDP's J of the same controls. The checks of its
arguments live in :mod:`mybot_env.envs.arguments`, its pickling in :mod:`mybot_env.envs.pickling`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco.mujoco_env import DEFAULT_SIZE, MujocoEnv
from gymnasium.error import ResetNeeded
from numpy.typing import ArrayLike

from mybot_env.arm_parameters import JOINT_RANGES
from mybot_env.cost import TrackingCost
from mybot_env.dynamics import get_state, set_state
from mybot_env.envs.arguments import (  # noqa: F401  (re-exported: the env's public constants)
    DEFAULT_ACTION_SCALE,
    DIVERGENCE_JOINT_SPEED,
    OBSERVATION_DIM,
    OBSERVATION_LAYOUT,
    configured_task,
    prepare_rendering,
    validated_action_scale,
    validated_noise_scale,
    validated_state_part,
    validated_torque_rate,
)
from mybot_env.envs.perturbed_plant import PerturbedPlant, PlantParameters, PlantPerturbation
from mybot_env.envs.pickling import EpisodePickle
from mybot_env.envs.step_kernels import (
    CHECK_DIVERGENCE,
    KERNEL_ACTION_DTYPES,
    NOT_FINITE,
    StepKernels,
)
from mybot_env.kinematics import ArmKinematics
from mybot_env.model import CONTROL_DIM, model_path
from mybot_env.reference import ReferenceTrajectory, compute_reference
from mybot_env.task import Task

_POSE_ERROR, _VELOCITY_ERROR, _START, _TARGET = (
    OBSERVATION_LAYOUT[name]
    for name in ("pose_error", "pose_velocity_error", "start_pose", "target_pose")
)
_ACTION_SHAPE = (CONTROL_DIM,)
_KERNEL_DTYPES = frozenset(map(np.dtype, KERNEL_ACTION_DTYPES))


class MyBotArmEnv(MujocoEnv, EpisodePickle):
    r"""The MyBot 7-DOF arm following the paper's reference from p0 to pN (``MyBotArm-v0``).

    ## Description

    The arm starts at the reference's first state x*_0 (the paper's p0 = [0, 0.1, -0.45, 0, 0,
    0]) and should track the reference x*, p*, pdot* of Sec. III to pN = [0.3, 0.1, 0, 0, 0, 0]
    in N = 200 steps of Ts = 0.01 s while changing its joint torques as little as possible.
    The state is the paper's x = [q, qdot, tau] (Sec. IV); the action sets the torque rate
    u = taudot. Each step holds tau over the step while MuJoCo integrates with RK4, then sets
    tau <- tau + u Ts (eqs. 15-16, :func:`mybot_env.dynamics.step`).

    ## Action Space

    ``Box(-1, 1, (7,), float32)``: the torque rate of each joint, u = action * ``action_scale``
    (default 64 Nm/s for every joint, :data:`DEFAULT_ACTION_SCALE`).

    | Num | Action                           | Min | Max | Joint | Unit (after scaling) |
    |-----|----------------------------------|-----|-----|-------|----------------------|
    | 0   | torque rate of shoulder pitch    | -1  | 1   | SHY   | Nm/s                 |
    | 1   | torque rate of shoulder roll     | -1  | 1   | SHX   | Nm/s                 |
    | 2   | torque rate of shoulder yaw      | -1  | 1   | SHZ   | Nm/s                 |
    | 3   | torque rate of elbow pitch       | -1  | 1   | ELY   | Nm/s                 |
    | 4   | torque rate of wrist yaw         | -1  | 1   | WRZ   | Nm/s                 |
    | 5   | torque rate of wrist pitch       | -1  | 1   | WRY   | Nm/s                 |
    | 6   | torque rate of wrist roll        | -1  | 1   | WRX   | Nm/s                 |

    Any float or integer array of shape (7,) is accepted and used at its full precision
    (float64 actions are not rounded to float32). Entries outside [-1, 1] are clipped to the
    box, ``info["action_clipped"]`` is then True, and the reward uses the clipped torque rate,
    the one actually applied. A wrong shape, a non-numeric dtype, NaN or inf raise ValueError.

    ## Observation Space

    ``Box(-inf, inf, (46,), float64)``, Markov for the time-varying reference: the reference
    is a function of (p0, pN, i) only, and all three are observed. Errors are to the reference
    at the current step i; Euler-angle errors are wrapped to (-pi, pi] as the cost wraps them.
    :data:`OBSERVATION_LAYOUT` names these slices.

    | Num   | Observation                                              | Unit         |
    |-------|----------------------------------------------------------|--------------|
    | 0-6   | joint positions q (SHY, SHX, SHZ, ELY, WRZ, WRY, WRX)    | rad          |
    | 7-13  | joint velocities qdot                                    | rad/s        |
    | 14-20 | joint torques tau                                        | Nm           |
    | 21-23 | end-effector position error p_i - p*_i (x, y, z)         | m            |
    | 24-26 | Z-Y-X Euler-angle error (psi, theta, phi), wrapped       | rad          |
    | 27-29 | end-effector linear-velocity error v_i - v*_i            | m/s          |
    | 30-32 | angular-velocity error omega_i - omega*_i (base frame)   | rad/s        |
    | 33    | phase i / N                                              | -            |
    | 34-39 | start pose p0 = [x, y, z, psi, theta, phi]               | m, rad       |
    | 40-45 | target pose pN                                           | m, rad       |

    ## Rewards

    Minus the cost of eq. (7), per step (:class:`mybot_env.cost.TrackingCost`): step i
    (i = 0..N-1) gives -l_i(x_i, u_i) with

        l_i = Ts/2 (e_i' W1 e_i + ev_i' W2 ev_i + u_i' W3 u_i),

    the pose and pose-velocity errors e_i, ev_i taken at x_i, the state the action is applied
    in. The last step also gives -l_N(x_N). So minus the return of an episode is exactly the
    J of its controls (:func:`mybot_env.cost.trajectory_cost`). ``info`` holds:

    - ``reward_pose``, ``reward_velocity``, ``reward_torque_rate``, ``reward_joint_range``:
      minus the W1, W2 and W3 terms and the joint-range term (:mod:`mybot_env.joint_range_cost`,
      zero while x_i keeps the task's margin inside the ranges) of this step (on the last step,
      with l_N's terms added), and ``reward_via_point``, minus the via-point term of a task
      with via points (:mod:`mybot_env.cost`, zero otherwise); they sum to the reward;
    - ``position_error``: |position of x_{i+1} - p*_{i+1}| in m (reset's info gives it for x_0:
      together the curve of the paper's Fig. 4);
    - ``torque_change``: |tau_{i+1} - tau_i| = Ts |u_i| in Nm (Euclidean norm);
    - ``torque_rate``: the u_i (7,) in Nm/s of the clipped action, the one the reward scores
      (and, without ``plant``, the one applied); ``action_clipped``: whether it was clipped;
    - ``diverged``: see Episode End.

    ## Starting State

    x*_0 of the reference: q from the IK of p0, qdot = 0 and the computed torque that holds the
    arm (eq. 5). With ``reset_noise_scale`` s > 0, uniform noise in [-s, s] is added to q
    (then clipped to the joint ranges) and to qdot, drawn from the generator seeded by
    ``reset(seed=...)``; the reference itself does not move. ``reset`` takes no options.

    ## Episode End

    - Truncation: after N steps, the env's own horizon. The registered ids declare the same
      limit, ``max_episode_steps`` = N = 200, so ``gym.make`` adds a ``TimeLimit`` that agrees
      with it and wrappers that read the spec (``TimeAwareObservation``) work. With
      ``horizon=H`` pass ``max_episode_steps=H`` to ``gym.make`` too; otherwise the earlier of
      the two limits ends the episode (the env's H if H < 200, the spec's 200 if H > 200). As
      with Gymnasium's time limits this is ``truncated``, although the observed phase makes
      step N a true end.
    - Termination: only if the simulation diverges (a non-finite joint velocity, or a norm above
      :data:`DIVERGENCE_JOINT_SPEED`); ``info["diverged"]`` is then True, the reward is the
      (finite) stage cost of the step and the observation is the last finite one. MuJoCo's
      automatic reset on bad accelerations is disabled in the env's model, so a divergence is
      reported instead of silently restarting the arm. Unreachable within the default action
      bound. Stepping after the end raises :class:`gymnasium.error.ResetNeeded`.

    ## Arguments

    ``gym.make("mybot_env:MyBotArm-v0", **kwargs)`` or ``MyBotArmEnv(**kwargs)``:

    | Parameter          | Type                 | Default        | Meaning                        |
    |--------------------|----------------------|----------------|--------------------------------|
    | task               | Task or None         | Task.paper()   | p0, pN, N, Ts, W, IK, gains    |
    | horizon            | int or None          | task's (200)   | N, overrides the task's        |
    | timestep           | float or None        | task's (0.01)  | Ts in s, overrides the task's  |
    | pose_weight        | float, (6,) or None  | task's (eq.17) | diagonal of W1                 |
    | velocity_weight    | float, (6,) or None  | task's (eq.17) | diagonal of W2                 |
    | torque_rate_weight | float, (7,) or None  | task's (eq.17) | diagonal of W3                 |
    | action_scale       | float or (7,)        | 64.0           | Nm/s of a unit action          |
    | reset_noise_scale  | float                | 0.0            | q, qdot noise at reset         |
    | plant              | PlantPerturbation,   | None           | a perturbed plant (see below)  |
    |                    | dict or None         |                |                                |
    | render_mode        | str or None          | None           | one of metadata's render_modes |
    | width, height      | int                  | 480, 480       | render size in pixels          |
    | camera_name        | str or None          | "side"         | MJCF camera ("side", "front")  |

    ## Public attributes (for the DDP expert and analysis)

    ``model``, ``data`` (MuJoCo, ``model.opt.timestep`` = Ts), ``task`` (:class:`Task`),
    ``reference`` (:class:`ReferenceTrajectory` of the task, on this model), ``cost``
    (:class:`TrackingCost`), ``kinematics`` (:class:`ArmKinematics` on this model), ``state``
    (the current x, (21,)), ``step_index`` (i of the current state), ``action_scale`` (7,),
    :meth:`torque_rate_from_action` and :meth:`action_from_torque_rate`; ``plant_model`` (the
    model that steps ``data``: ``model`` itself without ``plant``) and ``plant_parameters``.

    ## Perturbed plant

    ``plant=PlantPerturbation(...)`` (:mod:`mybot_env.envs.perturbed_plant`, which specifies it)
    steps a perturbed copy of the model, drawn at each reset from the reset seed: link masses,
    inertias and CoMs, joint damping and Coulomb friction, an actuation delay and torque-rate
    and observation noise. The reference, the cost and the observation stay the nominal
    model's; the start torque holds the perturbed arm at rest. Reset's ``info`` reports the
    drawn parameters, each step's ``info`` the applied torque rate (``applied_torque_rate``),
    and ``torque_change`` is then that of the applied one. Without ``plant`` nothing changes.

    ## Rendering

    Through Gymnasium's :class:`MujocoEnv` renderer, in every mode it offers: ``"rgb_array"``
    ((height, width, 3) uint8), ``"depth_array"`` ((height, width) float32) and
    ``"rgbd_tuple"`` (both, as a tuple) render offscreen; on a machine with no display and no
    ``MUJOCO_GL`` set the env sets ``MUJOCO_GL=egl``. ``"human"`` opens a GLFW window; without
    a display the constructor raises RuntimeError (GLFW would otherwise abort the whole
    process). Construction, ``reset`` and :meth:`set_state` run MuJoCo's whole forward pass,
    so the first frame of an episode already shows its start state.
    """

    metadata = {
        "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"],
        "render_fps": 100,
    }
    observation_dim: int = OBSERVATION_DIM
    """Size of the observation; a subclass that observes more of its task appends to it."""

    def __init__(
        self,
        task: Task | None = None,
        horizon: int | None = None,
        timestep: float | None = None,
        pose_weight: ArrayLike | None = None,
        velocity_weight: ArrayLike | None = None,
        torque_rate_weight: ArrayLike | None = None,
        action_scale: ArrayLike = DEFAULT_ACTION_SCALE,
        reset_noise_scale: float = 0.0,
        plant: PlantPerturbation | Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        width: int = DEFAULT_SIZE,
        height: int = DEFAULT_SIZE,
        camera_name: str | None = "side",
    ) -> None:
        EpisodePickle.__init__(
            self,
            task=task,
            horizon=horizon,
            timestep=timestep,
            pose_weight=pose_weight,
            velocity_weight=velocity_weight,
            torque_rate_weight=torque_rate_weight,
            action_scale=action_scale,
            reset_noise_scale=reset_noise_scale,
            plant=plant,
            render_mode=render_mode,
            width=width,
            height=height,
            camera_name=camera_name,
        )
        task = configured_task(
            task, horizon, timestep, pose_weight, velocity_weight, torque_rate_weight
        )
        self.action_scale = validated_action_scale(action_scale)
        self.reset_noise_scale = validated_noise_scale(reset_noise_scale)
        self._plant = None if plant is None else PerturbedPlant(PlantPerturbation.of(plant))
        prepare_rendering(render_mode, self.metadata["render_modes"])

        self._timestep = task.timestep  # read by _initialize_simulation (MujocoEnv) and step
        self.metadata = {**self.metadata, "render_fps": round(1.0 / task.timestep)}
        MujocoEnv.__init__(
            self,
            str(model_path()),
            frame_skip=1,
            observation_space=spaces.Box(-np.inf, np.inf, (self.observation_dim,), np.float64),
            render_mode=render_mode,
            width=width,
            height=height,
            camera_name=camera_name,
        )
        self.kinematics = ArmKinematics(self.model)
        self._qvel = self.data.qvel
        self._obs = np.zeros(self.observation_dim)
        self._kernels = StepKernels.of(self.data, self.kinematics.site_id, self._obs)
        self._frame = self._kernels.frame  # pose and pose velocity of the current state
        self._needs_reset = True
        self.step_index = 0
        self._install_reference(compute_reference(self.model, task))
        set_state(self.data, self.reference.initial_state)
        self._forward()
        self._update_observation()

    # ----------------------------------------------------------------------------- setup
    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        """MujocoEnv's model from the packaged MJCF, with Ts as its timestep and no auto-reset."""
        model, data = super()._initialize_simulation()
        model.opt.timestep = self._timestep
        model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
        return model, data

    def _set_action_space(self) -> spaces.Box:
        self.action_space = spaces.Box(-1.0, 1.0, (CONTROL_DIM,), np.float32)
        return self.action_space

    def _install_reference(self, reference: ReferenceTrajectory) -> None:
        """Make ``reference`` (and its task) the one the cost and the observation track."""
        self.reference = reference
        self.task = reference.task
        self.cost = TrackingCost.for_reference(reference)
        self._obs[_START] = self.task.start_pose
        self._obs[_TARGET] = self.task.target_pose
        self._kernels.install(self.cost, self.task, self.action_scale)

    # ------------------------------------------------------------------------ public API
    @classmethod
    def task_observation(cls, task: Task) -> np.ndarray:
        """The part of the observation that names the task, obs[34:]: [p0, pN] (12,)."""
        return np.concatenate([task.start_pose, task.target_pose])

    @classmethod
    def task_from_observation(cls, template: Task, task_observation: np.ndarray) -> Task:
        """The task that :meth:`task_observation` names, with ``template``'s N, Ts, weights,
        IK settings and gains (how the DDP expert finds an episode's reference)."""
        start, target = task_observation[:6].copy(), task_observation[6:12].copy()
        return replace(template, start_pose=start, target_pose=target)

    @property
    def plant_model(self) -> mujoco.MjModel:
        """The model that steps ``data``: the episode's perturbed copy of ``model`` with
        ``plant``, else (and before the first reset) ``model`` itself."""
        plant = self._plant
        return self.model if plant is None or plant.model is None else plant.model

    @property
    def plant_parameters(self) -> PlantParameters | None:
        """The episode's drawn plant parameters (None without ``plant`` or before a reset)."""
        return None if self._plant is None else self._plant.parameters

    @property
    def state(self) -> np.ndarray:
        """The current state x = [q, qdot, tau] (21,), a copy."""
        return get_state(self.data)

    def torque_rate_from_action(self, action: ArrayLike) -> np.ndarray:
        """The torque rate u (7,) in Nm/s that ``step(action)`` applies (clipped, scaled)."""
        return validated_torque_rate(action, self.action_scale)[0]

    def action_from_torque_rate(self, torque_rate: ArrayLike) -> np.ndarray:
        """The float64 action(s) (..., 7) that apply torque rate(s) u: u / action_scale.

        Not clipped: an entry outside [-1, 1] marks a u beyond the action bound, which
        ``step`` would clip. With the default power-of-two scale the round trip is exact.
        """
        torque_rate = np.asarray(torque_rate, dtype=float)
        if torque_rate.shape[-1:] != (CONTROL_DIM,):
            raise ValueError(
                f"torque_rate must have shape (..., {CONTROL_DIM}), got {torque_rate.shape}"
            )
        return torque_rate / self.action_scale

    def set_state(self, qpos: ArrayLike, qvel: ArrayLike, act: ArrayLike | None = None) -> None:
        """Set the arm's state x = [q, qdot, tau] in the current episode, then run the forward pass.

        Like :meth:`MujocoEnv.set_state`, with the torque ``act`` (tau, MuJoCo's actuator
        activations) as an optional third part: ``None`` keeps the current torques. The step
        index and the reference do not change, and the observation is recomputed for the new
        state, so the next ``step`` starts from it.
        """
        qpos = validated_state_part(qpos, self.model.nq, "qpos")
        qvel = validated_state_part(qvel, self.model.nv, "qvel")
        act = None if act is None else validated_state_part(act, self.model.na, "act")
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        if act is not None:
            self.data.act[:] = act
        self._forward()
        self._update_observation()

    # ---------------------------------------------------------------------- gym interface
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        gym.Env.reset(self, seed=seed)
        self._install_reference(self._episode_reference(options or {}))
        initial_state = self.reference.initial_state.copy()
        nq = self.model.nq
        noise = self.np_random.uniform(-self.reset_noise_scale, self.reset_noise_scale, size=2 * nq)
        initial_state[:nq] = np.clip(
            initial_state[:nq] + noise[:nq], JOINT_RANGES[:, 0], JOINT_RANGES[:, 1]
        )
        initial_state[nq : 2 * nq] += noise[nq:]
        plant = self._plant
        if plant is not None:  # the true arm, held at rest at x*_0 by its own gravity torque
            plant.reset(self.model, seed, self.np_random_seed)
            initial_state[2 * nq :] = plant.start_torque(self.reference)
        mujoco.mj_resetData(self.model, self.data)  # as mybot_env.dynamics.rollout does
        set_state(self.data, initial_state)
        self.step_index = 0
        self._needs_reset = False
        self._forward()
        info = {"position_error": self._update_observation()}
        if self.render_mode == "human":
            self.render()
        if plant is None:
            return self._obs.copy(), info
        return plant.observed(self._obs), info | plant.parameters.info()

    def _episode_reference(self, options: dict[str, Any]) -> ReferenceTrajectory:
        """The reference of the next episode: the paper task's, fixed."""
        if options:
            raise ValueError(
                f"{type(self).__name__}.reset takes no options, got {sorted(options)}; "
                "MyBotArmReach-v1 (and v0) accept start_pose and target_pose"
            )
        return self.reference

    def step(self, action: ArrayLike) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise ResetNeeded("the episode has ended (or not begun): call reset() before step()")
        if (
            type(action) is not np.ndarray
            or action.dtype not in _KERNEL_DTYPES
            or action.shape != _ACTION_SHAPE
        ):
            action = self._kernel_action(action)
        kernels, plant, i = self._kernels, self._plant, self.step_index
        # l_i's terms at x_i, eqs. (15)-(16), then x_{i+1} observed but for its Euler angles
        if plant is None:
            outcome, clipped = kernels.step(action, i)
            if outcome == NOT_FINITE:
                validated_torque_rate(action, self.action_scale)  # raises what is wrong
            torque_rate = applied = kernels.torque_rate.copy()
        else:
            torque_rate, clipped = validated_torque_rate(action, self.action_scale)
            applied = plant.applied_torque_rate(torque_rate)
            outcome = kernels.advance(torque_rate, applied, i)
        diverged = False
        if outcome == CHECK_DIVERGENCE:  # a joint speed near the bound, or not finite:
            # hypot is inf for an inf entry, NaN for a NaN one; both fail the comparison.
            diverged = not math.hypot(*self._qvel.tolist()) < DIVERGENCE_JOINT_SPEED
            if not diverged:
                mujoco.mj_kinematics(self.model, self.data)
                kernels.observe_state(i + 1)
        if diverged:  # l_i at x_i, whose errors to the reference the last observation holds
            stage = self.cost.stage_from_errors(
                self._obs[_POSE_ERROR], self._obs[_VELOCITY_ERROR], torque_rate, self._obs[:7]
            )
            pose, velocity, torque = stage.pose, stage.velocity, stage.torque_rate
            joint_range = kernels.joint_range_term()
            via = self.cost.via_point(i, self._frame[:6])
            error = self._obs[_POSE_ERROR]
            position_error = np.hypot(np.hypot(error[0], error[1]), error[2])
        else:  # l_i as well, then x_{i+1} observed (and l_N added on the last step)
            self.step_index = i = i + 1
            pose, velocity, torque, joint_range, via, position_error = kernels.finish(i)
        truncated = not diverged and i == self.cost.horizon
        self._needs_reset = diverged or truncated
        info = {
            "reward_pose": -pose,
            "reward_velocity": -velocity,
            "reward_torque_rate": -torque,
            "reward_joint_range": -joint_range,
            "reward_via_point": -via,
            "position_error": float(position_error),
            "torque_change": self._timestep * math.hypot(*applied.tolist()),
            "torque_rate": torque_rate,
            "action_clipped": clipped,
            "diverged": diverged,
        }
        if plant is not None:
            info["applied_torque_rate"] = applied
        if self.render_mode == "human":
            self.render()
        return (
            self._obs.copy() if plant is None else plant.observed(self._obs),
            -(pose + velocity + torque + joint_range + via),
            diverged,
            truncated,
            info,
        )

    # ------------------------------------------------------------------------- hot path
    def _kernel_action(self, action: ArrayLike) -> np.ndarray:
        """An action the compiled step takes (float64 or float32, (7,)) with the values of
        ``action``, an array or sequence of another real dtype.

        Raises
        ------
        ValueError
            As :func:`~mybot_env.envs.arguments.validated_torque_rate`, for a wrong shape, a
            non-numeric dtype, NaN or inf.
        """
        validated_torque_rate(action, self.action_scale)
        return np.asarray(action, dtype=np.float64)

    def _forward(self) -> None:
        """MuJoCo's whole forward pass of a newly set state (``mj_forward`` on the plant).

        Everything a renderer or an observer reads (camera and light poses, sites, geoms,
        accelerations, sensors) then belongs to this state, so ``render()`` right after
        ``reset()`` shows it. The constraint solver's warm start is cleared again, as
        :func:`mybot_env.dynamics.rollout` starts from a reset ``MjData``: the first step from
        this state is then bit-identical to the DDP's rollout of it. The step kernels are bound
        to the plant that steps from it. A step then updates only MuJoCo's kinematics: the
        cameras and lights are fixed in the world, so their poses stay valid, and geoms and
        sites are what a renderer reads.
        """
        plant_model = self.plant_model
        mujoco.mj_forward(plant_model, self.data)
        self.data.qacc_warmstart[:] = 0.0
        self._kernels.bind(plant_model, self.model, self.data)

    def _update_observation(self) -> float:
        """Pose, pose velocity (eq. 1) and observation of the current (kinematics') state; the
        position error's norm."""
        return self._kernels.observe(self.step_index)
