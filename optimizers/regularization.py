"""The regularization schedule of the DDP solver (Tassa, Erez and Todorov 2012, Sec. II-F).

The backward pass factorizes ``Q_uu + mu I``. After a failed backward pass or a rejected line
search ``mu`` grows, after an accepted step it shrinks, both by the quadratic schedule

    increase:  delta = max(delta_0, delta delta_0),    mu = max(mu_min, mu delta)
    decrease:  delta = min(1 / delta_0, delta / delta_0),  mu = mu delta  (0 below mu_min)

with ``delta_0`` = :attr:`DDPOptions.reg_factor` and ``mu_min`` = :attr:`DDPOptions.reg_min`:
repeated failures raise ``mu`` ever faster, and a run of successes returns it to 0 (plain
Newton / Gauss-Newton steps) quickly.
"""

from __future__ import annotations

from mybot.optimizers.ddp_options import DDPOptions

MAX_REGULARIZATION_AT_CONVERGENCE = 1e-5
"""Convergence is only declared while ``mu`` is below this value: a heavily regularized
backward pass yields small steps far from a minimum (Tassa's iLQG uses 1e-5)."""


def increase_regularization(reg: float, delta: float, o: DDPOptions) -> tuple[float, float]:
    """The next ``(mu, delta)`` after a failure (module docstring); the caller gives up once
    ``mu > o.reg_max``."""
    delta = max(o.reg_factor, delta * o.reg_factor)
    return max(o.reg_min, reg * delta), delta


def decrease_regularization(reg: float, delta: float, o: DDPOptions) -> tuple[float, float]:
    """The next ``(mu, delta)`` after an accepted step (module docstring)."""
    delta = min(1.0 / o.reg_factor, delta / o.reg_factor)
    reg *= delta
    return (reg if reg > o.reg_min else 0.0), delta
