"""Settings of :func:`optimizers.ddp.solve` (problem-independent: no task's presets here)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from mybot.optimizers.ddp_result import IterationLog


@dataclass
class DDPOptions:
    """Options of :func:`~optimizers.ddp.solve`.

    Attributes
    ----------
    method : {"ilqr", "ddp"}
        ``"ddp"`` adds the second-order dynamics terms ``V_x' . f_xx`` etc. to ``Q`` (the
        paper's eq. 11); ``"ilqr"`` leaves them out.
    max_iterations : int
        Maximum number of iterations, each one backward pass and at most one line search (a
        failed line search counts as an iteration).
    fixed_step : float in (0, 1], optional
        If set, every iteration takes this step (the paper's eps of eq. 14), without line
        search and without convergence checks, and accepts it even if the cost increases (only
        a non-finite trial is rejected). The solver then runs exactly ``max_iterations``
        iterations unless the regularization runs out.
    line_search_steps : tuple of float in (0, 1]
        Step sizes tried in order; the first that satisfies the acceptance test is taken.
    accept_ratio : float in [0, 1)
        A step is accepted if ``actual / expected reduction > accept_ratio`` (Tassa 2012's
        ``c_1``, an Armijo condition). The default 0.1 is Crocoddyl's ``th_acceptstep``: a
        smaller one accepts full steps whose quadratic model overshoots badly, iteration after
        iteration (a random reach crawled through 100 iterations at a ratio of about 0.03).
    overshoot_ratio : float in [0, 1], max_extrapolation : float >= 1
        After an accepted step ``alpha``, the minimizer ``a`` of the quadratic interpolant of
        the cost along the step (:func:`~optimizers.line_search.interpolated_step`), at most
        ``max_extrapolation * alpha``, is tried as well if it lies outside
        ``[overshoot_ratio * alpha, alpha / overshoot_ratio]``, and the cheaper of the two
        trials is taken: a model that misses curvature overshoots (``a < alpha``), one that
        overstates it stops short (``a > alpha``), and either converges only linearly with the
        model's step. ``overshoot_ratio = 0`` never tries it (Tassa 2012's line search).
    step_to_bounds : bool
        For a problem with :class:`~optimizers.problem.SoftStateBounds`: after a rejected
        first step, try the step whose linearized trajectory runs just the bounds' ``depth``
        past a threshold (:func:`~optimizers.line_search.step_to_bounds`) before halving on.
        Without it a step that the model (blind to a barrier it has not reached) sends deep
        into the barrier is halved until it stops short of it, iteration after iteration
        (a random reach spent 8 iterations and 44 trials on it, against 2 and 9 with it).
    residual_curvature : bool
        iLQR on a problem with :class:`~optimizers.problem.ResidualCurvature`: add the
        residuals' curvature to the Gauss-Newton ``l_xx``, as far as the backward pass stays
        positive definite without more regularization
        (:func:`~optimizers.ddp.curved_backward_pass`). Off by default: on random reaches of
        the MyBot arm it cut the slowest one's iterations (37 -> 27 and 34 -> 28 on two sets
        of 240) but slowed the typical reach (median solve time +7.6 % and +8.2 %), and on
        the second set the p99 iterations rose (24 -> 26).
    reg_init, reg_min, reg_max, reg_factor : float
        Regularization ``mu`` of ``Q_uu + mu I``: initial value, smallest non-zero value
        (below it ``mu`` drops to 0), value beyond which the solver gives up, and ``delta_0``
        of the quadratic schedule. ``reg_init = 0`` makes an LQ problem converge in one
        iteration.
    reg_min_relative : float >= 0
        The smallest non-zero ``mu`` is at least this times the smallest diagonal entry of
        ``l_uu`` (:func:`~optimizers.regularization.regularization_floor`): a ``mu`` far below
        the control cost's own curvature changes no step noticeably.
    tol_expected_reduction : float
        Converged when the full-step expected reduction is below
        ``tol_expected_reduction * |cost|``: the quadratic model's own estimate of the cost
        still to gain (``J - J*`` for an exact model) is below that fraction of the cost. A
        relative test, so that it means the same for a cost of 1e-4 as for one of 1 (an
        absolute ``1e-9 (1 + |cost|)`` would accept 1e-5 of a cost of 1e-4 still to gain, and
        demand 5e-8 of one of 2e-2), and invariant to the cost's units; a cost that tends to 0
        is left to ``tol_gradient``.
    tol_gradient : float
        Converged when :attr:`IterationLog.gradient_norm` is below this.
    u_min, u_max : array_like, shape (nu,) or scalar, optional
        Control limits (either may be omitted, meaning unbounded on that side).
    verbose : bool
        Print one line per iteration.
    callback : callable, optional
        Called with each :class:`IterationLog` as soon as the iteration ends.
    """

    method: Literal["ilqr", "ddp"] = "ilqr"
    max_iterations: int = 100
    fixed_step: float | None = None
    line_search_steps: tuple[float, ...] = tuple(0.5**j for j in range(11))
    accept_ratio: float = 0.1
    overshoot_ratio: float = 0.75
    max_extrapolation: float = 2.0
    step_to_bounds: bool = True
    residual_curvature: bool = False
    reg_init: float = 0.0
    reg_min: float = 1e-8
    reg_max: float = 1e10
    reg_factor: float = 1.6
    reg_min_relative: float = 1.0
    tol_expected_reduction: float = 1e-6
    tol_gradient: float = 1e-6
    u_min: np.ndarray | float | None = None
    u_max: np.ndarray | float | None = None
    verbose: bool = False
    callback: Callable[[IterationLog], None] | None = None

    def __post_init__(self) -> None:
        if self.method not in ("ilqr", "ddp"):
            raise ValueError(f"method must be 'ilqr' or 'ddp', got {self.method!r}")
        if int(self.max_iterations) != self.max_iterations or self.max_iterations < 1:
            raise ValueError(
                f"max_iterations must be a positive integer, got {self.max_iterations}"
            )
        if self.fixed_step is not None and not 0.0 < self.fixed_step <= 1.0:
            raise ValueError(f"fixed_step must be in (0, 1], got {self.fixed_step}")
        self.line_search_steps = tuple(float(a) for a in self.line_search_steps)
        if not self.line_search_steps or not all(0.0 < a <= 1.0 for a in self.line_search_steps):
            raise ValueError(
                f"line_search_steps must be a non-empty sequence of values in (0, 1], "
                f"got {self.line_search_steps}"
            )
        if not 0.0 <= self.accept_ratio < 1.0:
            raise ValueError(f"accept_ratio must be in [0, 1), got {self.accept_ratio}")
        if not 0.0 <= self.overshoot_ratio <= 1.0:
            raise ValueError(f"overshoot_ratio must be in [0, 1], got {self.overshoot_ratio}")
        if not self.max_extrapolation >= 1.0:
            raise ValueError(f"max_extrapolation must be >= 1, got {self.max_extrapolation}")
        if not 0.0 < self.reg_min <= self.reg_max:
            raise ValueError(
                f"need 0 < reg_min <= reg_max, got reg_min={self.reg_min}, reg_max={self.reg_max}"
            )
        if not 0.0 <= self.reg_init <= self.reg_max:
            raise ValueError(f"reg_init must be in [0, reg_max], got {self.reg_init}")
        if not self.reg_min_relative >= 0.0:
            raise ValueError(f"reg_min_relative must be >= 0, got {self.reg_min_relative}")
        if not self.reg_factor > 1.0:
            raise ValueError(f"reg_factor must be > 1, got {self.reg_factor}")
        if self.tol_expected_reduction < 0 or self.tol_gradient < 0:
            raise ValueError("tol_expected_reduction and tol_gradient must be >= 0")
        for name in ("u_min", "u_max"):
            value = getattr(self, name)
            if value is not None:
                value = np.array(value, dtype=float)
                if value.ndim > 1 or np.isnan(value).any():
                    raise ValueError(f"{name} must be a scalar or a 1-D array without NaN")
                setattr(self, name, value)
        if self.u_min is not None and self.u_max is not None:
            try:
                crossed = np.any(self.u_min > self.u_max)
            except ValueError as error:
                raise ValueError(f"u_min and u_max have incompatible shapes: {error}") from error
            if crossed:
                raise ValueError(f"u_min must be <= u_max, got {self.u_min} and {self.u_max}")

    @property
    def trial_steps(self) -> tuple[float, ...]:
        """The step sizes one iteration tries: ``(fixed_step,)`` or ``line_search_steps``."""
        return (self.fixed_step,) if self.fixed_step is not None else self.line_search_steps


def control_bounds(
    options: DDPOptions, nu: int
) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
    """``options.u_min``/``u_max`` broadcast to (nu,) (an omitted side is -inf/+inf), or
    ``(None, None)`` for an unconstrained problem.

    Raises
    ------
    ValueError
        If a limit does not broadcast to ``(nu,)``.
    """
    if options.u_min is None and options.u_max is None:
        return None, None
    bounds = []
    for name, value, default in (
        ("u_min", options.u_min, -np.inf),
        ("u_max", options.u_max, np.inf),
    ):
        try:
            bounds.append(np.broadcast_to(default if value is None else value, (nu,)).copy())
        except ValueError as error:
            raise ValueError(
                f"options.{name} has shape {np.shape(value)}, expected ({nu},) = "
                "(problem.control_dim,) or a scalar"
            ) from error
    return bounds[0], bounds[1]
