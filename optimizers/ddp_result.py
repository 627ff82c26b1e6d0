"""What :func:`optimizers.ddp.solve` returns: its status, its per-iteration log and its result."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np


class DDPStatus(StrEnum):
    """Why :func:`~optimizers.ddp.solve` stopped; compares equal to its string value."""

    CONVERGED_GRADIENT = "converged_gradient"
    CONVERGED_EXPECTED_REDUCTION = "converged_expected_reduction"
    MAX_ITERATIONS = "max_iterations"
    REGULARIZATION_EXCEEDED = "regularization_exceeded"
    LINE_SEARCH_FAILED = "line_search_failed"
    FIXED_STEP = "fixed_step"


@dataclass
class IterationLog:
    """Record of one solver iteration (one backward pass and at most one line search).

    Attributes
    ----------
    iteration : int
        Zero-based iteration index.
    cost : float
        Cost of the nominal trajectory at the end of the iteration.
    expected_reduction : float
        Reduction predicted by the quadratic model for ``step`` (for the full step when no
        forward pass ran).
    actual_reduction : float
        Cost reduction of the last forward trial; ``-inf`` if it was not finite, 0 if none ran.
    step : float
        Step size ``alpha`` of the last forward trial, 0 if no forward pass ran.
    regularization : float
        ``mu`` used by the successful backward pass.
    gradient_norm : float
        ``max_i,j |k_ij| / (|U_ij| + 1)`` (Tassa 2012's gradient criterion, maximum form).
    accepted : bool
        Whether the nominal trajectory was replaced.
    time_derivatives, time_backward, time_forward : float
        Seconds spent in each phase of this iteration.
    rollouts : int
        Forward trials the line search rolled out (0 if none ran).
    """

    iteration: int
    cost: float
    expected_reduction: float
    actual_reduction: float
    step: float
    regularization: float
    gradient_norm: float
    accepted: bool
    time_derivatives: float
    time_backward: float
    time_forward: float
    rollouts: int


@dataclass
class DDPResult:
    """Output of :func:`~optimizers.ddp.solve`.

    Attributes
    ----------
    X, U : ndarray, shapes (N+1, nx) and (N, nu)
        Final trajectory: the best one found, except with ``fixed_step`` where it is the last
        accepted one. Always finite.
    k, K : ndarray, shapes (N, nu) and (N, nu, nx)
        Feedforward and feedback gains of the last successful backward pass (computed around
        the trajectory of that iteration, :attr:`expansion_X`; around ``X, U`` when
        converged). Zero if none succeeded.
    value_gradient, value_hessian : ndarray, shapes (N+1, nx) and (N+1, nx, nx)
        ``V_x`` and ``V_xx`` of the same backward pass at steps 0..N (row N: ``l_x``, ``l_xx``
        of the terminal cost l_N, the paper's eq. 12), eq. (11) of Tassa 2012: with
        ``dx = x - expansion_X[i]``, ``V_x . dx + 0.5 dx' V_xx dx`` is the pass's quadratic
        model of how the optimal cost-to-go ``l_i + ... + l_N`` from state x at step i differs
        from its value at ``expansion_X[i]``. At a converged solution ``expansion_X`` is ``X``
        and ``V_x[0]`` is the gradient of the optimal cost with respect to ``x0``. For
        ``method="ilqr"`` the curvature is Gauss-Newton (the problem's ``l_xx``, no
        ``V_x . f_xx`` terms). Zero if no pass succeeded.
    expansion_X : ndarray, shape (N+1, nx)
        States of the trajectory that pass expanded around: ``X`` itself when the solver
        converged or no step was accepted after the pass, else the trajectory before the last
        accepted step (always so with ``fixed_step``); the initial rollout if no pass
        succeeded.
    cost : float
        Cost of ``X, U``.
    cost_history : list of float
        Initial cost followed by the cost after each accepted iteration.
    log : list of IterationLog
    status : DDPStatus
    iterations : int
        Number of iterations run (``len(log)``).
    timings : dict
        Seconds spent in ``"derivatives"``, ``"backward"``, ``"forward"`` and ``"total"``.
    warm_start : DDPResult or None
        The solve a planner ran to make this one's initial controls (the coarse-grid solve of
        :func:`mybot.planning.plan.plan`), whether or not they were taken; ``None`` where
        there was none. :func:`~optimizers.ddp.solve` itself never sets it.
    """

    X: np.ndarray
    U: np.ndarray
    k: np.ndarray
    K: np.ndarray
    value_gradient: np.ndarray
    value_hessian: np.ndarray
    expansion_X: np.ndarray
    cost: float
    cost_history: list[float]
    log: list[IterationLog]
    status: DDPStatus
    iterations: int
    timings: dict[str, float] = field(default_factory=dict)
    warm_start: DDPResult | None = None

    @property
    def converged(self) -> bool:
        """Whether a stopping criterion (gradient or expected reduction) was met."""
        return self.status in (
            DDPStatus.CONVERGED_GRADIENT,
            DDPStatus.CONVERGED_EXPECTED_REDUCTION,
        )
