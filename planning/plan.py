"""Planning a task: the problem of its reference, solved from a warm start with a preset.

:func:`plan` builds the :class:`~mybot.planning.problem.MyBotProblem` of a task and
solves it with a preset of :mod:`mybot.planning.presets` (solver settings and derivative
provider); with the default preset it starts from the task's optimum on a coarser time grid
(:func:`coarse_warm_start`, :mod:`mybot.planning.coarse_start`), the paper preset from eq. (9)'s
controls; with ``initial_controls`` either starts from the caller's controls instead (e.g. a
learned policy's rollout, :mod:`mybot.agents.policy_warm_start`). A plan that leaves a joint
range is then solved again with the ranges as constraints
(:mod:`mybot.planning.joint_range_constraint`), unless ``joint_ranges="soft"``.
"""

from __future__ import annotations

import dataclasses
from typing import Literal, NamedTuple

import mujoco
import numpy as np
from numpy.typing import ArrayLike

from mybot.optimizers.ddp import DDPOptions, DDPResult, solve
from mybot.optimizers.ddp_options import control_bounds
from mybot.planning.coarse_start import (
    COARSE_FACTOR,
    COARSE_TOLERANCE,
    coarse_model,
    coarsened_reference,
    refined_plan,
)
from mybot.planning.joint_range_constraint import solve_within_ranges
from mybot.planning.presets import Preset, default_provider, preset_options, preset_provider
from mybot.planning.problem import MyBotProblem
from mybot_env.model import CONTROL_DIM, load_model
from mybot_env.reference import ReferenceTrajectory, compute_reference
from mybot_env.task import Task


class WarmStart(NamedTuple):
    """What :func:`coarse_warm_start` chose: the initial controls, and the coarse solve behind
    them (``None`` where there was none)."""

    controls: np.ndarray
    coarse: DDPResult | None


def coarse_warm_start(
    problem: MyBotProblem, options: DDPOptions, factor: int | None = COARSE_FACTOR
) -> WarmStart:
    """Initial controls (N, 7) for solving ``problem`` (a whole task) from the optimum of
    its task on the grid ``factor`` times coarser (:mod:`mybot.planning.coarse_start`): the
    controls of the fine closed-loop rollout that tracks the coarse plan with its own gains
    (:func:`~mybot.planning.coarse_start.refined_plan`), with the coarse solve. Eq. (9)'s controls
    (without a coarse solve) for ``factor=None``, where that grid does not exist and for
    ``options`` with a ``fixed_step`` (the paper's DDP starts from eq. 9); eq. (9)'s controls
    (with the coarse solve) where the coarse plan's cost more on ``problem``.

    Raises ``ValueError`` for a ``factor`` that is neither ``None`` nor an integer >= 2, and
    for a problem with a terminal cost that would be solved on a coarse grid.

    The coarse solve runs from the coarse eq.-(9) controls on :func:`default_provider`'s
    derivatives of the coarse model with ``options``, but stops once its expected reduction is
    below :data:`COARSE_TOLERANCE` of J (where ``options`` asks for less): the fine solve
    replaces the last digits anyway."""
    reference = problem.reference
    coarse_reference = None if factor is None else coarsened_reference(reference, factor)
    if coarse_reference is None or options.fixed_step is not None:
        return WarmStart(problem.initial_controls(), None)
    if problem.terminal_cost is not None:
        raise ValueError(
            "coarse_warm_start plans a whole task; a problem with a terminal cost (a receding-"
            "horizon window) has none on the coarse grid: warm-start it from its own plan"
        )
    model = coarse_model(problem.model, factor)
    coarse = MyBotProblem(
        model,
        coarse_reference,
        provider=default_provider(model),
        initial_state=problem.initial_state,
    )
    coarse_options = dataclasses.replace(
        options,
        tol_expected_reduction=max(options.tol_expected_reduction, COARSE_TOLERANCE),
        verbose=False,
        callback=None,
    )
    result = solve(coarse, coarse.initial_state, coarse.initial_controls(), coarse_options)
    states, controls = problem.closed_loop_rollout(
        *refined_plan(result.X, result.U, result.K, factor),
        *control_bounds(options, CONTROL_DIM),
    )
    start = problem.initial_controls()
    if problem.cost(states, controls) >= problem.cost(
        problem.rollout(problem.initial_state, start), start
    ):
        controls = start
    return WarmStart(controls, result)


def plan(
    task: Task | None = None,
    preset: Preset = "default",
    method: Literal["ilqr", "ddp"] | None = None,
    model: mujoco.MjModel | None = None,
    coarse_factor: int | None | Literal["default"] = "default",
    reference: ReferenceTrajectory | None = None,
    initial_state: np.ndarray | None = None,
    initial_controls: ArrayLike | None = None,
    joint_ranges: Literal["hard", "soft"] = "hard",
    **options: object,
) -> DDPResult:
    """Optimize ``task``'s reference (Sec. III) with DDP or iLQR (Sec. IV).

    Parameters
    ----------
    task : Task, optional
        The motion to plan; ``reference``'s task, or :meth:`Task.paper`, by default.
    preset : {"default", "paper"}
        Solver settings and derivatives of :mod:`mybot.planning.presets`: ``"default"``, the
        robust iLQR on analytic derivatives; ``"paper"``, the paper's 10 full-DDP iterations at
        the fixed step eps = 0.7 on Table II's finite differences.
    method : {"ilqr", "ddp"}, optional
        Overrides the preset's method.
    model : mujoco.MjModel, optional
        The arm that steps; ``load_model(timestep=task.timestep)`` by default. A perturbed
        plant (``env.unwrapped.plant_model``, :mod:`mybot_env.envs.perturbed_plant`) is planned
        on its own dynamics: with analytic derivatives where they model it (scaled masses,
        inertias, centres of mass, joint damping), MuJoCo's finite differences where they do
        not (friction loss; :func:`~mybot.planning.presets.default_provider`).
    coarse_factor : int, None or "default"
        With the ``"default"`` preset, the solver starts from the task's optimum on a grid
        this many times coarser (:func:`coarse_warm_start`, :mod:`mybot.planning.coarse_start`)
        where that grid exists; ``None`` starts from eq. (9)'s controls, as the ``"paper"``
        preset always does. ``"default"``: :data:`~mybot.planning.coarse_start.COARSE_FACTOR`,
        or no coarse solve where ``initial_controls`` are given.
    reference : ReferenceTrajectory, optional
        ``task``'s reference, which the cost tracks and whose eq. (9) controls start the
        solve; ``compute_reference(model, task)`` by default. A perturbed env's reward tracks the
        nominal model's (``env.unwrapped.reference``), not the plant's.
    initial_state : array_like, shape (21,), optional
        x_0; the reference's x*_0 by default. A perturbed env starts at x*_0 with the plant's
        holding torque (``env.unwrapped.state`` after reset).
    initial_controls : array_like, shape (N, 7), optional
        The solver's first guess, torque rates u_i in Nm/s (clipped into the control limits,
        as every first guess is), instead of the preset's warm start: e.g. a learned policy's
        rollout on the task (:func:`mybot.agents.policy_warm_start.policy_warm_start`). Not
        with a ``coarse_factor``, which chooses the start these replace.
    joint_ranges : {"hard", "soft"}
        ``"hard"`` (default): where the solve leaves a joint range (of ``model``) by more than
        :data:`~mybot.planning.joint_range_constraint.RANGE_TOLERANCE`, it goes on with the
        ranges as constraints, by an augmented-Lagrangian outer loop
        (:func:`~mybot.planning.joint_range_constraint.solve_within_ranges`); a plan inside
        every range is returned as solved. ``"soft"``: the joint-range term of the cost alone,
        a barrier that a plan may ride past a range's end.
    **options
        Further :class:`DDPOptions` fields (``max_iterations``, ``verbose``, ...).

    Returns
    -------
    DDPResult
        ``cost_history[0]`` is the cost of the first iterate: the reference's own where the
        solve starts from eq. (9)'s controls, which reproduce it. ``warm_start`` is the
        coarse-grid solve, ``None`` where none ran (eq. 9's or ``initial_controls``).

    Raises
    ------
    ValueError
        For an unknown preset, invalid options, a reference whose horizon or Ts is not
        ``model``'s and ``task``'s, an ``initial_state`` that is not 21 finite numbers, or
        ``initial_controls`` that are not (N, 7) finite numbers or come with a
        ``coarse_factor``, or a ``joint_ranges`` other than "hard" and "soft".
    """
    if joint_ranges not in ("hard", "soft"):
        raise ValueError(
            f"joint_ranges must be 'hard' (the ranges as constraints) or 'soft' (the cost's "
            f"barrier alone), got {joint_ranges!r}"
        )
    if initial_controls is not None and coarse_factor != "default":
        raise ValueError(
            f"give initial_controls or coarse_factor (got {coarse_factor!r}), not both: the "
            "initial controls replace the warm start that coarse_factor chooses"
        )
    if task is None:
        task = Task.paper() if reference is None else reference.task
    if initial_controls is not None:
        initial_controls = checked_controls(initial_controls, task.horizon)
    model = load_model(timestep=task.timestep) if model is None else model
    settings = preset_options(preset, method, **options)
    if reference is None:
        reference = compute_reference(model, task)
    problem = MyBotProblem(
        model, reference, provider=preset_provider(model, preset), initial_state=initial_state
    )
    if initial_controls is not None:
        warm = WarmStart(initial_controls, None)
    else:
        factor = COARSE_FACTOR if coarse_factor == "default" else coarse_factor
        warm = coarse_warm_start(problem, settings, factor if preset == "default" else None)
    result = solve(problem, problem.initial_state, warm.controls, settings)
    if joint_ranges == "hard":
        result = solve_within_ranges(problem, result, settings)
    result.warm_start = warm.coarse
    return result


def checked_controls(controls: ArrayLike, horizon: int) -> np.ndarray:
    """``controls`` as a float array (N, 7) of torque rates for a task of ``horizon`` N steps.

    Raises
    ------
    ValueError
        If they are not numbers of shape (N, 7), or not all finite.
    """
    try:
        array = np.array(controls, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"initial_controls must be numbers (torque rates in Nm/s), got {type(controls)}"
        ) from error
    if array.shape != (horizon, CONTROL_DIM):
        raise ValueError(
            f"initial_controls must have shape ({horizon}, {CONTROL_DIM}) (one torque rate per "
            f"step of the task's horizon), got {array.shape}"
        )
    if not np.isfinite(array).all():
        step = int(np.argmax(~np.isfinite(array).all(axis=1)))
        raise ValueError(f"initial_controls must be finite; step {step} is {array[step].tolist()}")
    return array
