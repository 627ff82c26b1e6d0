"""One RK4 step of the serial chain with the torque held, and its exact Jacobian, batched.

The step of :func:`mybot_env.dynamics.step` advances (q, qdot) by one classical RK4 step of
f(q, qdot; tau) = [qdot, qdd(q, qdot, tau)] with tau held (eqs. 6, 15). This module evaluates it
and its Jacobian with the compiled forward dynamics and derivatives of
:mod:`mybot_env.rigid_body_dynamics`, for many states at once, spread over the cores: the
(q, qdot) rows of the step Jacobians F_x, F_u of the DDP's analytic derivative provider.

With z = (q, qdot, tau), stage j evaluates f(q, qdot; tau) = [qdot, qdd] at
X_j = (q, qdot) + c_j k_{j-1} (c = 0, h/2, h/2, h; k_0 = 0), and with G_j = [d qdd/dq,
d qdd/dqdot, M^-1] (n x 3n) at X_j and K_j = d k_j / dz,

    K_j = [ [0, I, 0] + c_j K_{j-1}[qdd rows] ;  G_j + c_j G_j[:, :2n] K_{j-1} ],
    d (q, qdot)_{i+1} / dz = [I_2n, 0] + h/6 (K_1 + 2 K_2 + 2 K_3 + K_4),

the same tableau as MuJoCo's ``mj_RungeKutta``. Every stage state is also checked against the
joint ranges, where MuJoCo would add a limit force that this module does not model.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import numba
import numpy as np

from mybot_env.chain import ChainGeometry, ChainInertia, SerialChain
from mybot_env.rigid_body_dynamics import allocate_workspace, forward_dynamics_into


class JointBounds(NamedTuple):
    """(n,) bounds a stage state's q must keep within, else it is flagged."""

    lower: np.ndarray
    upper: np.ndarray


class StepOutputs(NamedTuple):
    """What :func:`rk4_step` fills, for B states."""

    reached: np.ndarray
    """(B, 2n) the reached (q, qdot)."""
    jacobian: np.ndarray
    """(B, 2n, 3n) d (q, qdot)_{i+1} / d (q, qdot, tau), or (0, 2n, 3n) without derivatives."""
    outside: np.ndarray
    """(B,) bool: a stage state left the bounds."""


def rk4_step(
    chain: SerialChain,
    states: np.ndarray,
    timestep: float,
    lower: np.ndarray,
    upper: np.ndarray,
    derivatives: bool,
    threads: int = 1,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """One RK4 step of (q, qdot) with tau held, for each of ``states`` (B, 3n) = [q, qdot, tau].

    Returns the reached (q, qdot) (B, 2n), their Jacobian d(q, qdot)_{i+1} / d(q, qdot, tau)
    (B, 2n, 3n) if ``derivatives`` (else None), and whether a stage state left
    [``lower``, ``upper``] (B,). With ``threads`` > 1 the states are split into that many
    contiguous slices run by numba's parallel layer, except in a process forked from one
    that may have used it: GNU OpenMP, numba's layer here, kills a forked child that uses it
    (``multiprocessing``'s default start method forks), so a child runs the slices in turn.
    """
    states = np.ascontiguousarray(states, dtype=float)
    count, n = len(states), chain.dof
    if states.ndim != 2 or states.shape[1] != 3 * n:
        raise ValueError(f"states has shape {states.shape}, expected (B, {3 * n})")
    out = StepOutputs(
        np.empty((count, 2 * n)),
        np.empty((count, 2 * n, 3 * n) if derivatives else (0, 2 * n, 3 * n)),
        np.zeros(count, dtype=np.bool_),
    )
    bounds = JointBounds(
        np.ascontiguousarray(lower, dtype=float), np.ascontiguousarray(upper, dtype=float)
    )
    arguments = (chain, states, float(timestep), bounds, bool(derivatives), out)
    if threads > 1 and count > 1 and not _forked:
        _rk4_parallel(*arguments, min(threads, count))
    else:
        _rk4_range(*arguments, 0, count)
    return out.reached, (out.jacobian if derivatives else None), out.outside


_forked = False
"""Whether this process is a fork child (it then keeps off numba's OpenMP layer)."""


def _mark_forked() -> None:
    global _forked
    _forked = True


os.register_at_fork(after_in_child=_mark_forked)


@numba.njit(cache=True, parallel=True)
def _rk4_parallel(chain, states, h, bounds, derivatives, out, chunks):
    """:func:`_rk4_range` over ``chunks`` contiguous slices of ``states`` on numba's threads.

    numba's parallel loop takes arrays, not tuples of them, into its body: the named tuples
    are unpacked here and rebuilt inside it."""
    count = states.shape[0]
    qpos0, body_pos, body_quat, axis = chain.geometry
    mass, com, inertia, armature, damping, gravity = chain.inertia
    lower, upper = bounds
    reached, jacobian, outside = out
    for chunk in numba.prange(chunks):
        _rk4_range(
            SerialChain(
                ChainGeometry(qpos0, body_pos, body_quat, axis),
                ChainInertia(mass, com, inertia, armature, damping, gravity),
            ),
            states,
            h,
            JointBounds(lower, upper),
            derivatives,
            StepOutputs(reached, jacobian, outside),
            chunk * count // chunks,
            (chunk + 1) * count // chunks,
        )


@numba.njit(cache=True, nogil=True)
def _rk4_range(chain, states, h, bounds, derivatives, out, start, stop):
    """:func:`rk4_step`'s loop over ``states[start:stop]``."""
    n = states.shape[1] // 3
    lower, upper = bounds.lower, bounds.upper
    reached, jacobian, outside = out.reached, out.jacobian, out.outside
    if start < stop:
        workspace = allocate_workspace(n)
        qdd, G = np.empty(n), np.empty((n, 3 * n))
        stage_q, stage_v, k_q, k_v = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        sum_q, sum_v = np.empty(n), np.empty(n)
        slope, new_slope = np.empty((2 * n, 3 * n)), np.empty((2 * n, 3 * n))
        slope_sum = np.empty((2 * n, 3 * n))
        for s in range(start, stop):
            q, qdot, tau = states[s, :n], states[s, n : 2 * n], states[s, 2 * n : 3 * n]
            k_q[:] = 0.0
            k_v[:] = 0.0
            sum_q[:] = 0.0
            sum_v[:] = 0.0
            slope[:] = 0.0
            slope_sum[:] = 0.0
            for stage in range(4):
                c = (0.0, 0.5, 0.5, 1.0)[stage] * h  # RK4 tableau, as MuJoCo's mj_RungeKutta
                weight = (1.0, 2.0, 2.0, 1.0)[stage]
                for r in range(n):
                    stage_q[r] = q[r] + c * k_q[r]
                    stage_v[r] = qdot[r] + c * k_v[r]
                    if stage_q[r] < lower[r] or stage_q[r] > upper[r]:
                        outside[s] = True
                forward_dynamics_into(chain, stage_q, stage_v, tau, derivatives, workspace, qdd, G)
                for r in range(n):
                    k_q[r] = stage_v[r]
                    k_v[r] = qdd[r]
                    sum_q[r] += weight * stage_v[r]
                    sum_v[r] += weight * qdd[r]
                if derivatives:
                    # K_j = [[0, I, 0] + c K_{j-1}[qdd rows]; G_j + c G_j[:, :2n] K_{j-1}]
                    for r in range(n):
                        for col in range(3 * n):
                            new_slope[r, col] = c * slope[n + r, col]
                        new_slope[r, n + r] += 1.0
                        for col in range(3 * n):
                            value = 0.0
                            if c != 0.0:
                                for k in range(2 * n):
                                    value += G[r, k] * slope[k, col]
                            new_slope[n + r, col] = G[r, col] + c * value
                    for r in range(2 * n):
                        for col in range(3 * n):
                            slope[r, col] = new_slope[r, col]
                            slope_sum[r, col] += weight * new_slope[r, col]
            for r in range(n):
                reached[s, r] = q[r] + h / 6.0 * sum_q[r]
                reached[s, n + r] = qdot[r] + h / 6.0 * sum_v[r]
            if derivatives:
                for r in range(2 * n):
                    for col in range(3 * n):
                        jacobian[s, r, col] = h / 6.0 * slope_sum[r, col]
                    jacobian[s, r, r] += 1.0
