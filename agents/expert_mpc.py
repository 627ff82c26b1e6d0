"""The expert's model-predictive control: re-planning the rest of a reach from the observed state.

In mode ``"mpc"``, :class:`~mybot.agents.expert.DDPExpert` re-solves, at the episode's first step
and then every ``replan_every`` steps, the tail problem from the observed x_i over steps i..N
(cost l_i + ... + l_N of eq. 7 on the tail of the same reference,
:func:`~mybot.agents.expert_plans.reference_tail`), for at most ``mpc_iterations`` iterations,
warm-started from the previous plan (the nominal one at the first step) shifted to step i and run
in closed loop from x_i (:func:`closed_loop_warm_start`). Between re-plans it applies the latest
plan in closed loop. Without disturbances inside the episode (the env is deterministic after
reset) its J is then at most the closed-loop expert's, up to round-off: each re-plan starts from
closed loop's trajectory and the line search accepts only decreases.

With ``mpc_horizon = H`` the re-plan is receding-horizon instead: it solves only steps i..M,
M = min(i + H, N), of the same reference, so its time no longer grows with the remaining
horizon. The window's cost is l_i + ... + l_{M-1} + l_M, where l_M is eq. 7's terminal form at
step M (the pose and pose-velocity terms of the stage cost l_M, without its torque-rate term:
nothing acts at M inside the window); at M = N that is the real l_N. For M < N,
``window_terminal`` says what stands for the steps beyond M:

``"value"`` (default)
    The nominal plan's cost-to-go beyond l_M: the quadratic model of l_M + ... + l_N from its
    last backward pass (eqs. 10-12) less l_M's pose and pose-velocity terms, which the window
    keeps exactly (:class:`~mybot.agents.expert_plans.CostToGo`). No term is counted twice, and
    a window from the nominal trajectory is stationary at the nominal plan, which MPC then
    replays. The model is quadratic around the nominal trajectory, so the gap to full-horizon
    MPC shrinks with the window.
``"stage"``
    Nothing: the window is myopic about the steps beyond M (``benchmarks/bench_mpc.py``
    measures what that costs against full-horizon MPC).

Either way a window's J (:attr:`~mybot.agents.expert_plans.Plan.cost`,
:attr:`~mybot.agents.expert_plans.SolveRecord.cost`) is what its solver minimized, terminal term
included; the environment's reward is eq. (7) alone. Windows lose the guarantee above; the plan
beyond the previous window's end is warm-started from the nominal plan in closed loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from mybot.agents.expert_plans import NominalPlan, Plan, reference_tail
from mybot.planning.derivatives import DynamicsDerivativeProvider
from mybot.planning.problem import MyBotProblem
from mybot_env.model import CONTROL_DIM

WindowTerminal = Literal["value", "stage"]
WINDOW_TERMINALS: tuple[str, ...] = ("value", "stage")


@dataclass
class MPCTrack:
    """The MPC state of one observation row (one env of a VecEnv): the key of its reference, its
    latest plan and the last step it acted at."""

    key: bytes
    plan: Plan
    last_step: int

    def is_new_episode(self, key: bytes, i: int) -> bool:
        """Whether an observation of reference ``key`` at step ``i`` starts another episode: a
        new reference, step 0, or time that went back (a reset)."""
        return key != self.key or i == 0 or i < self.last_step


def tail_problem(
    model: mujoco.MjModel,
    provider: DynamicsDerivativeProvider,
    nominal: NominalPlan,
    start: int,
    stop: int,
) -> MyBotProblem:
    """The problem of steps ``start..stop`` of the nominal plan's reference; a window that ends
    before N closes with the nominal plan's cost-to-go beyond l_stop where the nominal plan has
    one (``window_terminal="value"``, module docstring)."""
    terminal_cost = None
    if nominal.cost_to_go is not None and stop < nominal.reference.task.horizon:
        terminal_cost = nominal.cost_to_go.terminal_cost(stop)
    return MyBotProblem(
        model,
        reference_tail(nominal.reference, start, stop),
        provider=provider,
        terminal_cost=terminal_cost,
    )


def closed_loop_warm_start(
    problem: MyBotProblem, nominal: Plan, previous: Plan, start: int, x: np.ndarray
) -> np.ndarray:
    """Torque rates of the tail ``problem`` (from step ``start``) that ``previous`` applies in
    closed loop from ``x`` (u_j = U_j + K_j (x_j - X_j) along the model), continued past its end
    (a window's) by the ``nominal`` plan in closed loop.

    The solver's first iterate is then what the closed-loop expert would do from x, and its line
    search only accepts decreases, so a re-plan never predicts a higher tail cost than closed
    loop from the same state.
    """
    controls = np.empty((problem.horizon, CONTROL_DIM))
    state = x
    for j in range(problem.horizon):
        source = previous if start + j < previous.stop else nominal
        controls[j] = source.torque_rate(start + j, state, feedback=True)
        state = problem.step(j, state, controls[j])
    return controls
