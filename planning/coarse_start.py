"""A warm start from the same task on a coarser time grid: nested iteration in time for the DDP.

A random reach whose optimum lies far from its reference (the arm slides along its self-motion
toward a joint range, or far from the computed-torque posture) takes the Gauss-Newton iLQR
many iterations from eq. (9)'s controls, and each iteration sweeps all N steps. The same task on
a grid F times coarser, N / F steps of F Ts with the reference sampled at every F-th step, has
nearly the same optimal motion, and each of its iterations costs a fraction as much (about 2/5
at F = 4 and N = 200: the problem's per-call costs do not shrink with N). Its optimal plan,
carried to the fine grid by a closed-loop rollout under its own gains (:func:`refined_plan`),
starts the fine solve near the fine optimum, where the fine solve converges in a few
iterations. This is nested iteration, the coarse-to-fine start of multigrid methods (Briggs,
Henson and McCormick, A Multigrid Tutorial, 2000, Sec. 3), and the reason trajectory
optimizers refine a coarse mesh (Betts, Practical Methods for Optimal Control, 2010,
Sec. 4.7).

The fine problem, its cost (eq. 7 around the fine reference) and its stopping tests are
unchanged: only the first iterate differs. Where both starts reach one optimum, the two
converged plans differ by the stopping tolerance (J within 1.8e-6 on 479 of 480 random
reaches); but a local method's optimum depends on its start, and on one of those reaches the
coarse start settled in another local optimum, 4.1 % higher. The coarse problem is the fine
one's in every other respect: the same model with timestep F Ts, the same weights and
joint-range thresholds (they belong to the task's start posture), the same solver options.
"""

from __future__ import annotations

import copy
import dataclasses

import mujoco
import numpy as np

from mybot_env.reference import MinimumJerkPath, ReferenceTrajectory

COARSE_FACTOR = 4
"""F of the default warm start: the paper's grid of N = 200 steps of 10 ms becomes 50 of 40 ms,
where RK4 is still accurate for the arm (computed torque's kp = 100 s^-2 gives h omega = 0.4)."""

COARSE_TOLERANCE = 1e-4
"""The coarse solve's stopping tolerance on the expected reduction, relative to J: its optimum
is only the fine solve's first iterate, and its tail of small Gauss-Newton steps buys the fine
solve nothing (on 21 random reaches, with the coarse torque rates held open loop: 286 coarse
iterations at 1e-5 against 247 at 1e-4, for 114 fine iterations against 116); at 1e-3 the fine
solve needed 174."""


def check_coarse_factor(factor: int) -> None:
    """Raise ``ValueError`` unless ``factor`` is an integer >= 2 (a coarsening factor)."""
    if not (isinstance(factor, int | np.integer) and factor >= 2):
        raise ValueError(
            f"coarse_factor must be None or an integer >= 2, got {factor!r} "
            "(coarse_factor=None starts from eq. (9)'s controls)"
        )


def coarsened_reference(reference: ReferenceTrajectory, factor: int) -> ReferenceTrajectory | None:
    """``reference`` sampled at every ``factor``-th step, as the reference of the same task on
    the grid of N / ``factor`` steps of ``factor`` Ts; ``None`` where that grid does not exist
    (N not a multiple of ``factor``, or a via point off it).

    The states, poses and pose velocities are the fine ones at the coarse nodes, and the
    actions are eq. (9)'s on the coarse grid, (tau*_{k+F} - tau*_k) / (F Ts), so the coarse
    cost tracks the fine reference itself (not a reference recomputed on the coarse grid).

    Raises
    ------
    ValueError
        If ``factor`` is not an integer >= 2.
    """
    check_coarse_factor(factor)
    task = reference.task
    if task.horizon % factor:
        return None
    try:
        coarse_task = dataclasses.replace(
            task, horizon=task.horizon // factor, timestep=task.timestep * factor
        )
    except ValueError:  # a via point between coarse nodes
        return None
    nodes = slice(None, None, factor)
    states = reference.states[nodes]
    nv = states.shape[1] // 3
    desired = reference.desired
    return dataclasses.replace(
        reference,
        task=coarse_task,
        states=states,
        actions=np.diff(states[:, 2 * nv :], axis=0) / coarse_task.timestep,
        poses=reference.poses[nodes],
        pose_velocities=reference.pose_velocities[nodes],
        times=reference.times[nodes],
        desired=MinimumJerkPath(
            desired.positions[nodes], desired.velocities[nodes], desired.accelerations[nodes]
        ),
    )


def coarse_model(model: mujoco.MjModel, factor: int) -> mujoco.MjModel:
    """A copy of ``model`` whose timestep is ``factor`` times its own."""
    coarse = copy.copy(model)
    coarse.opt.timestep = model.opt.timestep * factor
    return coarse


def refined_plan(
    states: np.ndarray, controls: np.ndarray, gains: np.ndarray, factor: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A coarse plan, states (M+1, nx), controls (M, nu) and feedback gains (M, nu, nx), as
    the nominal states (M F + 1, nx), feedforward (M F, nu) and gains (M F, nu, nx) of a
    closed-loop rollout on the grid ``factor`` = F times finer: the states interpolated
    linearly between the coarse nodes, each torque rate and gain held over its F fine steps.

    Rolled out open loop, the held torque rates give the fine torque the coarse one at every
    node (eq. 16 on both grids), but q and qdot drift from the coarse plan over the horizon
    (the coarse RK4 step holds each torque F times as long); the coarse gains hold the fine
    rollout near the coarse plan, and that rollout's controls are the fine warm start."""
    fine = np.arange(len(controls) * factor + 1) / factor
    node = np.minimum(fine.astype(int), len(controls) - 1)
    weight = (fine - node)[:, None]
    nominal = (1.0 - weight) * states[node] + weight * states[node + 1]
    return nominal, np.repeat(controls, factor, axis=0), np.repeat(gains, factor, axis=0)
