"""The DDP expert (paper Sec. IV) as a policy with stable-baselines3's ``predict``.

:class:`DDPExpert` plans with :class:`mybot.planning.problem.MyBotProblem` on a copy of the
environment's own MuJoCo model and around the episode's own reference (Sec. III), so it
minimizes exactly the J of eq. (7) that the environment's rewards sum to, under exactly the
step of eqs. (15)-(16) that ``env.step`` takes. It reads everything it needs from the
observation (:data:`mybot_env.envs.mybot_arm.OBSERVATION_LAYOUT`): the state x = obs[0:21],
the step index i = round(N obs[33]) and the reference's start and target poses obs[34:46],
which together with the env's task template (N, Ts, W1..W3, IK settings, gains) determine the
reference. One expert therefore serves any number of envs of the same id (a VecEnv's rows).

Modes
-----
``"open_loop"``
    u_i = U_i: the nominal DDP controls, planned once per reference from its nominal initial
    state x*_0 (eq. 9 start), whatever the observed state.
``"closed_loop"``
    u_i = U_i + K_i (x_i - X_i): the same plan with the DDP's feedback gains K (the forward
    pass of eq. 14 at eps = 0). It corrects reset noise to first order.
``"mpc"``
    Model-predictive control: every ``replan_every`` steps it re-solves the rest of the
    reach (or a receding window of ``mpc_horizon`` steps) from the observed x_i, warm-started
    from its latest plan in closed loop, and applies the latest plan in closed loop between
    re-plans (:mod:`mybot.agents.expert_mpc`). Without disturbances inside the episode its J is
    at most the closed-loop expert's.

The DDP's controls are torque rates u; the expert returns env actions a = u / action_scale
(float64, exact for the default power-of-two scale). An action outside [-1, 1] (a plan or a
feedback correction beyond the env's action bound) is clipped to the box, as ``env.step``
would, and counted in :attr:`DDPExpert.clipped_actions`. To plan within the bound instead, pass
``options=DDPOptions(u_min=..., u_max=...)``.

The plan types (:func:`reference_tail`, :class:`Plan`, :class:`CostToGo`, :class:`SolveRecord`)
live in :mod:`mybot.agents.expert_plans`, the observation checks and :data:`PHASE_TOLERANCE` in
:mod:`mybot.agents.expert_observations`, the MPC re-plan and :data:`WINDOW_TERMINALS` in
:mod:`mybot.agents.expert_mpc`.
"""

from __future__ import annotations

import copy
import time
import warnings
from collections import OrderedDict
from dataclasses import replace
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike

from mybot.agents.expert_mpc import (
    WINDOW_TERMINALS,
    MPCTrack,
    WindowTerminal,
    closed_loop_warm_start,
    tail_problem,
)
from mybot.agents.expert_observations import (
    STATE,
    TASK,
    episode_starts,
    observation_batch,
    step_indices,
)
from mybot.agents.expert_plans import (
    NOT_CONVERGED,
    CostToGo,
    NominalPlan,
    Plan,
    SolveRecord,
)
from mybot.optimizers.ddp import DDPOptions, DDPResult, solve
from mybot.planning.coarse_start import COARSE_FACTOR, check_coarse_factor
from mybot.planning.derivatives import DynamicsDerivativeProvider
from mybot.planning.plan import coarse_warm_start
from mybot.planning.presets import default_provider
from mybot.planning.problem import MyBotProblem
from mybot_env.envs.mybot_arm import MyBotArmEnv
from mybot_env.inverse_kinematics import InverseKinematicsError
from mybot_env.model import CONTROL_DIM
from mybot_env.reference import ReferenceTrajectory, compute_reference

ExpertMode = Literal["closed_loop", "open_loop", "mpc"]
EXPERT_MODES: tuple[str, ...] = ("closed_loop", "open_loop", "mpc")

PLAN_CACHE_SIZE = 16
"""Nominal plans kept (one per reference, least recently used dropped first)."""


class DDPExpert:
    """The DDP expert of Sec. IV as a policy: ``predict(obs) -> (actions, state)``.

    Parameters
    ----------
    env : MyBotArmEnv, gymnasium.Env or str
        The environment the expert acts in (wrappers are looked through) or its id
        (``"mybot_env:MyBotArm-v0"``, ``"mybot_env:MyBotArmReach-v0"``), made with
        ``env_kwargs``. The expert keeps a copy of its model, its task template and its
        action scale; it never steps it.
    mode : {"closed_loop", "open_loop", "mpc"}
        See the module docstring.
    replan_every : int
        MPC: steps between re-plans (``"mpc"`` only).
    mpc_iterations : int
        MPC: maximum solver iterations of a re-plan (``"mpc"`` only).
    mpc_horizon : int, optional
        MPC: steps H of a re-plan's window i..min(i + H, N) (receding horizon, see the module
        docstring); None (default) re-plans over the whole remaining horizon i..N. Must be at
        least ``replan_every`` so that a plan lasts until the next re-plan.
    window_terminal : {"value", "stage"}
        MPC with ``mpc_horizon``: the terminal cost of a window that ends before N, the
        nominal plan's cost-to-go (``"value"``, default) or none beyond eq. 7's terminal form
        (``"stage"``, myopic); see the module docstring.
    options : DDPOptions, optional
        Solver settings of the nominal plans (default: ``DDPOptions()``, the robust iLQR of
        :func:`mybot.planning.plan.plan`); MPC re-plans use them with
        ``max_iterations=mpc_iterations``.
    provider : DynamicsDerivativeProvider, optional
        Dynamics derivatives; by default those that fit the expert's model
        (:func:`~mybot.planning.presets.default_provider`: compiled analytic Jacobians, fast
        enough for MPC at the control rate, or finite differences of MuJoCo's step where the
        compiled dynamics do not describe the model).
    env_kwargs : dict, optional
        Keywords of ``gym.make`` when ``env`` is an id.
    coarse_factor : int or None
        A nominal plan starts from its task's optimum on a grid this many times coarser, as
        :func:`mybot.planning.plan.plan` does (:func:`~mybot.planning.plan.
        coarse_warm_start`); ``None``, or ``options`` with a ``fixed_step`` (the paper's DDP),
        start from eq. (9)'s controls.

    Attributes
    ----------
    solves : list of SolveRecord
        Every solver call, in order (nominal plans and MPC re-plans).
    clipped_actions : int
        Actions that had to be clipped to [-1, 1].

    Notes
    -----
    A new episode is noticed per observation row by ``episode_start``, by a step index of 0 or
    one lower than the row's last, or by start and target poses that differ from the row's
    current reference; on MyBotArmReach-v0 the new poses make the expert build their
    reference and plan for the new target. Nominal plans are cached per reference
    (:data:`PLAN_CACHE_SIZE`), so the fixed paper task is planned once.
    """

    def __init__(
        self,
        env: MyBotArmEnv | gym.Env | str,
        mode: ExpertMode = "closed_loop",
        replan_every: int = 10,
        mpc_iterations: int = 3,
        mpc_horizon: int | None = None,
        window_terminal: WindowTerminal = "value",
        options: DDPOptions | None = None,
        provider: DynamicsDerivativeProvider | None = None,
        env_kwargs: dict[str, Any] | None = None,
        coarse_factor: int | None = COARSE_FACTOR,
    ) -> None:
        if mode not in EXPERT_MODES:
            raise ValueError(f"mode must be one of {EXPERT_MODES}, got {mode!r}")
        for name, value in (("replan_every", replan_every), ("mpc_iterations", mpc_iterations)):
            if not (isinstance(value, int | np.integer) and value >= 1):
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if mpc_horizon is not None and not (
            isinstance(mpc_horizon, int | np.integer) and mpc_horizon >= replan_every
        ):
            raise ValueError(
                f"mpc_horizon must be None or an integer >= replan_every = {replan_every}, got "
                f"{mpc_horizon!r}"
            )
        if coarse_factor is not None:
            check_coarse_factor(coarse_factor)
        if window_terminal not in WINDOW_TERMINALS:
            raise ValueError(
                f"window_terminal must be one of {WINDOW_TERMINALS}, got {window_terminal!r}"
            )
        if options is not None and not isinstance(options, DDPOptions):
            raise TypeError(f"options must be a DDPOptions, got {type(options).__name__}")
        unwrapped = self._unwrap(env, env_kwargs)
        self.mode: ExpertMode = mode
        self.replan_every = int(replan_every)
        self.mpc_iterations = int(mpc_iterations)
        self.mpc_horizon = None if mpc_horizon is None else int(mpc_horizon)
        self.window_terminal: WindowTerminal = window_terminal
        self.options = options if options is not None else DDPOptions()
        self.coarse_factor = coarse_factor
        self.model = copy.deepcopy(unwrapped.model)
        self.task = unwrapped.task
        self.horizon = self.task.horizon
        self.action_scale = unwrapped.action_scale.copy()
        self._owns_provider = provider is None
        self.provider = provider if provider is not None else default_provider(self.model)
        self.solves: list[SolveRecord] = []
        self.clipped_actions = 0
        self._env_type = type(unwrapped)  # how observations name tasks
        self._observation_dim = unwrapped.observation_dim
        self._references = {self._key_of(unwrapped.task): unwrapped.reference}
        self._plans: OrderedDict[bytes, NominalPlan] = OrderedDict()
        self._tracks: dict[int, MPCTrack] = {}
        if isinstance(env, str):
            unwrapped.close()

    @staticmethod
    def _unwrap(env: MyBotArmEnv | gym.Env | str, env_kwargs: dict[str, Any] | None) -> MyBotArmEnv:
        if isinstance(env, str):
            env = gym.make(env, **(env_kwargs or {}))
        elif env_kwargs:
            raise ValueError("env_kwargs are only used with an env id; this env is already made")
        unwrapped = getattr(env, "unwrapped", env)
        if not isinstance(unwrapped, MyBotArmEnv):
            raise TypeError(
                "DDPExpert needs a MyBot arm env (MyBotArmEnv, MyBotArmReachEnv, a wrapper of "
                f"one, or its id), got {type(unwrapped).__name__}"
            )
        return unwrapped

    def _key_of(self, task: Any) -> bytes:
        return self._env_type.task_observation(task).tobytes()

    # ------------------------------------------------------------------------ public API
    def predict(
        self,
        observation: ArrayLike,
        state: Any = None,
        episode_start: ArrayLike | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Actions for one observation (46,) or a batch (n, 46), as SB3's ``predict``.

        Parameters
        ----------
        observation : array_like, shape (46,) or (n, 46)
            Observations of the MyBot env (row r is env r of a VecEnv).
        state : any
            Returned unchanged (the expert has no recurrent state; MPC keeps its own per row).
        episode_start : array_like of bool, shape (n,), optional
            True for rows whose observation is the first of an episode.
        deterministic : bool
            Ignored: the expert is deterministic.

        Returns
        -------
        actions : ndarray, shape (7,) or (n, 7), float64
            Env actions in [-1, 1].
        state : any
            ``state``, unchanged.

        Raises
        ------
        ValueError
            For an observation of the wrong shape, with NaN or inf, with a phase that is not
            i/N for a step 0 <= i < N of the expert's horizon, or with poses the IK cannot
            reach.
        """
        batch, single = observation_batch(observation, self._observation_dim)
        starts = episode_starts(episode_start, len(batch))
        steps = step_indices(batch, self.horizon)
        actions = np.empty((len(batch), CONTROL_DIM))
        for row, (obs, i, start) in enumerate(zip(batch, steps, starts, strict=True)):
            actions[row] = self._torque_rate(row, obs, int(i), bool(start)) / self.action_scale
        outside = np.any(np.abs(actions) > 1.0, axis=1)
        if outside.any():
            self.clipped_actions += int(outside.sum())
            actions = np.clip(actions, -1.0, 1.0)
        return (actions[0] if single else actions), state

    def nominal_plan(self, observation: ArrayLike) -> Plan:
        """The open- and closed-loop plan of the reference an observation (46,) names.

        Solved from the reference's x*_0, with the coarse-grid optimum (``coarse_factor``) or
        the reference's controls (eq. 9) as the initial guess, exactly as
        :func:`mybot.planning.plan.plan`, and cached.
        """
        batch, single = observation_batch(observation, self._observation_dim)
        if not single:
            raise ValueError(f"nominal_plan takes one observation (46,), got {batch.shape}")
        return self._nominal(batch[0]).plan

    def close(self) -> None:
        """Release the threads of the expert's own derivative provider (not a given one); the
        expert cannot plan new references afterwards."""
        if self._owns_provider:
            self.provider.close()

    def settings(self) -> dict[str, Any]:
        """JSON-serializable description of the expert (for demonstration metadata)."""
        options = {
            name: value.tolist() if isinstance(value, np.ndarray) else value
            for name, value in vars(self.options).items()
            if name != "callback"
        }
        settings: dict[str, Any] = {
            "name": type(self).__name__,
            "mode": self.mode,
            "coarse_factor": self.coarse_factor,
        }
        if self.mode == "mpc":
            settings |= {
                "replan_every": self.replan_every,
                "mpc_iterations": self.mpc_iterations,
                "mpc_horizon": self.mpc_horizon,
                "window_terminal": self.window_terminal,
            }
        return settings | {"options": options, "provider": type(self.provider).__name__}

    # -------------------------------------------------------------------------- planning
    @property
    def _uses_cost_to_go(self) -> bool:
        """Whether MPC windows end with the nominal plan's cost-to-go."""
        return (
            self.mode == "mpc" and self.mpc_horizon is not None and self.window_terminal == "value"
        )

    def _torque_rate(self, row: int, obs: np.ndarray, i: int, episode_start: bool) -> np.ndarray:
        nominal = self._nominal(obs)
        x = obs[STATE]
        if self.mode != "mpc":
            return nominal.plan.torque_rate(i, x, feedback=self.mode == "closed_loop")
        key = obs[TASK].tobytes()
        track = self._tracks.get(row)
        if episode_start or track is None or track.is_new_episode(key, i):
            plan = self._replan(nominal, nominal.plan, i, x)
            track = self._tracks[row] = MPCTrack(key, plan, i)
        elif i - track.plan.start >= self.replan_every:
            track.plan = self._replan(nominal, track.plan, i, x)
        track.last_step = i
        return track.plan.torque_rate(i, x, feedback=True)

    def _nominal(self, obs: np.ndarray) -> NominalPlan:
        key = obs[TASK].tobytes()
        if key in self._plans:
            self._plans.move_to_end(key)
            return self._plans[key]
        reference = self._references.pop(key, None)
        if reference is None:
            reference = self._reference_for(obs)
        problem = MyBotProblem(self.model, reference, provider=self.provider)
        controls = coarse_warm_start(problem, self.options, self.coarse_factor).controls
        result = self._solve(problem, 0, reference.initial_state, controls, nominal=True)
        plan = Plan.from_result(0, result)
        if plan.status in NOT_CONVERGED:
            task = reference.task
            warnings.warn(
                f"the nominal DDP plan of the task from p0 = {np.round(task.start_pose, 4)} "
                f"to pN = {np.round(task.target_pose, 4)} did not converge: status "
                f"{plan.status.value!r} after {result.iterations} iterations, "
                f"{NOT_CONVERGED[plan.status]} (cost {plan.cost:.6g}); the expert uses the best "
                "trajectory found",
                RuntimeWarning,
                stacklevel=3,
            )
        cost_to_go = None
        if self._uses_cost_to_go:
            cost_to_go = CostToGo.of_plan(problem, result, self.options.method == "ddp")
        nominal = self._plans[key] = NominalPlan(reference, plan, cost_to_go)
        if len(self._plans) > PLAN_CACHE_SIZE:
            self._plans.popitem(last=False)
        return nominal

    def _reference_for(self, obs: np.ndarray) -> ReferenceTrajectory:
        poses = obs[TASK]
        task = self._env_type.task_from_observation(self.task, poses)
        try:
            return compute_reference(self.model, task)
        except InverseKinematicsError as error:
            raise ValueError(
                f"the observation's start pose {poses[:6].tolist()} and target pose "
                f"{poses[6:].tolist()} have no reference: {error}"
            ) from error

    def _replan(self, nominal: NominalPlan, previous: Plan, i: int, x: np.ndarray) -> Plan:
        """MPC: solve the tail i..N (or the window i..min(i + H, N)) from x for at most
        ``mpc_iterations`` iterations, warm-started from ``previous`` in closed loop
        (:mod:`mybot.agents.expert_mpc`)."""
        stop = self.horizon if self.mpc_horizon is None else min(i + self.mpc_horizon, self.horizon)
        problem = tail_problem(self.model, self.provider, nominal, i, stop)
        warm_start = closed_loop_warm_start(problem, nominal.plan, previous, i, x)
        return Plan.from_result(i, self._solve(problem, i, x, warm_start, nominal=False))

    def _solve(
        self, problem: MyBotProblem, start: int, x0: np.ndarray, U0: np.ndarray, nominal: bool
    ) -> DDPResult:
        """Run the solver (nominal settings, or at most ``mpc_iterations``) and log the call."""
        options = self.options
        if not nominal:
            options = replace(options, max_iterations=self.mpc_iterations)
        begin = time.perf_counter()
        result = solve(problem, x0, U0, options)
        seconds = time.perf_counter() - begin
        self.solves.append(
            SolveRecord(
                step=start,
                horizon=problem.horizon,
                iterations=result.iterations,
                seconds=seconds,
                cost=result.cost,
                status=result.status,
                nominal=nominal,
            )
        )
        return result
