"""The regularization schedule of the DDP solver (Tassa, Erez and Todorov 2012, Sec. II-F).

The backward pass factorizes ``Q_uu + mu I``. After a failed backward pass or a rejected line
search ``mu`` grows, after an accepted step it shrinks, both by the quadratic schedule

    increase:  delta = max(delta_0, delta delta_0),    mu = max(mu_min, mu delta)
    decrease:  delta = min(1 / delta_0, delta / delta_0),  mu = mu delta  (0 below mu_min)

with ``delta_0`` = :attr:`DDPOptions.reg_factor` and ``mu_min`` the
:func:`regularization_floor` (:attr:`DDPOptions.reg_min`, raised to the scale of the control
cost's curvature ``l_uu``): repeated failures raise ``mu`` ever faster, and a run of successes
returns it to 0 (plain Newton / Gauss-Newton steps) quickly.
"""

from __future__ import annotations

import numpy as np

from mybot.optimizers.ddp_options import DDPOptions

MAX_REGULARIZATION_AT_CONVERGENCE = 1e-5
"""Convergence is only declared while ``mu`` is below this value: a heavily regularized
backward pass yields small steps far from a minimum (Tassa's iLQG uses 1e-5)."""


def regularization_floor(luu: np.ndarray, o: DDPOptions) -> float:
    """``mu_min``: the larger of ``o.reg_min`` and ``o.reg_min_relative`` times the smallest
    diagonal entry of the control cost's Hessian ``l_uu`` (N, nu, nu) over the horizon.

    ``Q_uu = l_uu + F_u' V'_xx F_u`` is at least ``l_uu`` where ``V'_xx`` is positive
    semidefinite, so a ``mu`` far below ``l_uu``'s smallest eigenvalue changes the step by
    less than ``mu`` over that eigenvalue, in every direction: the schedule's climb through
    such values from a tiny ``reg_min`` is failed line searches spent for nothing (one problem
    with ``l_uu`` = 1e-5 I climbed from 1e-8 through 5 of them before a step was accepted).
    The diagonal bounds that eigenvalue from above; a negative one leaves ``o.reg_min``."""
    diagonal = np.diagonal(np.asarray(luu), axis1=-2, axis2=-1)
    scale = float(np.min(diagonal)) if diagonal.size else 0.0
    return max(o.reg_min, o.reg_min_relative * scale)


def increase_regularization(
    reg: float, delta: float, o: DDPOptions, floor: float
) -> tuple[float, float]:
    """The next ``(mu, delta)`` after a failure (module docstring), ``mu`` at least ``floor``
    (:func:`regularization_floor`); the caller gives up once ``mu > o.reg_max``."""
    delta = max(o.reg_factor, delta * o.reg_factor)
    return max(floor, reg * delta), delta


def decrease_regularization(
    reg: float, delta: float, o: DDPOptions, floor: float
) -> tuple[float, float]:
    """The next ``(mu, delta)`` after an accepted step (module docstring); 0 below ``floor``."""
    delta = min(1.0 / o.reg_factor, delta / o.reg_factor)
    reg *= delta
    return (reg if reg > floor else 0.0), delta
