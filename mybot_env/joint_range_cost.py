"""The joint-range term of the cost: a C2 quadratic barrier that keeps plans inside the ranges.

The paper models no joint range but q4 <= 0; MuJoCo enforces :data:`JOINT_RANGES` with a
limit constraint whose force switches on at the range's end, which makes the step
non-smooth there. A random reach whose optimum presses against a range then leaves the
smooth region, its derivatives stop predicting the step, and DDP's line search fails. This
term keeps every planned state a margin inside the ranges, where the step is smooth:

    l^q_i(q_i) = Ts/2 w sum_j psi(d_ij),   d_ij = max(0, lower_j - q_ij, q_ij - upper_j),

    psi(d) = d^3 / (3 s)             for 0 <= d <= s,
    psi(d) = d^2 - s d + s^2 / 3     for d >= s,

added to l_i of eq. (7) at every step i = 0..N (to l_N too), with the onset width
s = :data:`ONSET`. psi'' rises linearly from 0 at the threshold to 2 at d = s and stays 2
beyond: far past the threshold the term is Crocoddyl's state-bound cost (a quadratic-barrier
activation, ``ActivationModelQuadraticBarrier``, on the joint positions) shifted by s / 2;
inside [lower, upper] it is exactly zero.

Why this method. It is a fixed, smooth term of the one cost, so (a) the environment's reward
carries the same term and minus the return of a plan's controls is still exactly its J; (b) its
gradient and Hessian are exact and cheap (diagonal in q), so it enters DDP's l_x, l_xx with no
change to the solver; (c) it is zero wherever a trajectory keeps clear of the ranges, so tasks
that do not approach them (the paper's) keep their optimum exactly. The cubic onset makes the
term C2 where the plain quadratic barrier (psi = d^2) is only C1: that one's curvature jumps
from 0 to 2 at the threshold, so near an optimum that touches a threshold the Gauss-Newton
model of one iterate misses (or invents) curvature 2 Ts w at the steps whose state crosses it,
and the iterations converge linearly, stepping across the kink and back. With psi'' continuous
the model's error is of the order of the step. psi <= d^2 everywhere (beyond the onset
d^2 - psi = s d - s^2 / 3: the threshold in effect moves s / 2 outward, small beside the
margin), so no plan's J can rise against the quadratic barrier's. A barrier whose curvature
starts before the threshold (so that the model sees it coming) would charge states inside
[lower, upper], the paper's start among them, and change their optima; an interior (log)
barrier changes every optimum and is undefined for a state outside the range (a noisy start on a
limit). The penalty is not a hard constraint: inside the margin a plan may trade l^q against
tracking, so the margin is set wider than any depth d the default weight lets tracking buy
(checked over random reaches by ``benchmarks/bench_joint_ranges.py``). Where the threshold is
the range's end itself (a start on a limit), a plan can still ride past it; the planner then
holds the ranges as constraints, by an augmented-Lagrangian outer loop on top of this term
(:mod:`mybot.planning.joint_range_constraint`).

The activation thresholds: ``lower = lo + margin``, ``upper = hi - margin``, except where the
task's start posture q*_0 already lies inside the margin (the paper's p0 has q4 = 0, exactly on
ELY's limit). There the threshold is q*_0 itself: the start pays nothing, and the term only
resists moving further toward the limit than the start is. The thresholds belong to the task
(its start posture), not to the state a plan starts from, so the nominal plan, every receding-
horizon window of it and the environment score one and the same J.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from mybot_env.arm_parameters import JOINT_RANGES

ONSET = 0.01
"""The onset width s (rad) of psi (module docstring, :func:`barrier_profile`): a fifth of the
default margin, so the barrier is at full curvature well before a state gets near the range."""


@numba.njit(cache=True)
def joint_range_term(q, half_ts_weight, lower, upper):
    """Compiled l^q of one configuration ``q`` (7,), with ``half_ts_weight`` = Ts w / 2 (the
    environment's reward calls it once per step); psi as :func:`barrier_profile`."""
    onset = ONSET
    total = 0.0
    for j in range(len(q)):
        d = max(lower[j] - q[j], q[j] - upper[j])
        if d <= 0.0:
            continue
        if d < onset:
            total += d**3 / (3.0 * onset)
        else:
            total += d * d - onset * d + onset * onset / 3.0
    return half_ts_weight * total


@dataclass(frozen=True)
class JointRangeBarrier:
    """l^q of the module docstring: thresholds ``lower``, ``upper`` (7,) in rad, the weight w
    (1/rad^2) and Ts (s)."""

    lower: np.ndarray
    upper: np.ndarray
    weight: float
    timestep: float

    @classmethod
    def for_start(
        cls,
        start_positions: np.ndarray,
        margin: float,
        weight: float,
        timestep: float,
        ranges: np.ndarray = JOINT_RANGES,
    ) -> JointRangeBarrier:
        """The barrier ``margin`` rad inside ``ranges`` (7, 2), moved out to the start posture
        q*_0 (7,) where that lies inside the margin.

        Raises
        ------
        ValueError
            For a negative or non-finite margin or weight, a margin of at least half a range,
            or a start posture outside the ranges.
        """
        start = np.asarray(start_positions, dtype=float)
        ranges = np.asarray(ranges, dtype=float)
        if not (np.isfinite(margin) and margin >= 0 and np.isfinite(weight) and weight >= 0):
            raise ValueError(
                f"joint-range margin and weight must be finite and >= 0, got {margin!r} and "
                f"{weight!r}"
            )
        if np.any(2 * margin >= ranges[:, 1] - ranges[:, 0]):
            raise ValueError(
                f"joint-range margin {margin} rad leaves no free range: it must be below half "
                f"the narrowest range ({0.5 * float(np.min(np.diff(ranges, axis=1))):.3f} rad)"
            )
        if (
            start.shape != (len(ranges),)
            or np.any(start < ranges[:, 0] - 1e-12)
            or np.any(start > ranges[:, 1] + 1e-12)
        ):
            raise ValueError(
                f"the start posture {start.tolist()} must be {len(ranges)} joint positions "
                f"inside the ranges {ranges.tolist()}"
            )
        return cls(
            lower=np.minimum(ranges[:, 0] + margin, start),
            upper=np.maximum(ranges[:, 1] - margin, start),
            weight=float(weight),
            timestep=float(timestep),
        )

    @property
    def half_ts_weight(self) -> float:
        """Ts w / 2, the factor of :func:`joint_range_term`."""
        return 0.5 * self.timestep * self.weight

    def excess(self, positions: np.ndarray) -> np.ndarray:
        """How far each q lies beyond its threshold (rad): negative below ``lower``, positive
        above ``upper``, zero between, shape of ``positions`` (..., 7)."""
        positions = np.asarray(positions, dtype=float)
        return np.minimum(positions - self.lower, 0.0) + np.maximum(positions - self.upper, 0.0)

    def values(self, positions: np.ndarray) -> np.ndarray:
        """l^q of each configuration in ``positions`` (T, 7), shape (T,)."""
        return self.half_ts_weight * np.sum(barrier_profile(self.excess(positions))[0], axis=-1)

    def gradient(self, positions: np.ndarray) -> np.ndarray:
        """dl^q/dq, shape (T, 7): Ts w / 2 times psi'(|e|) sign(e), e the excess."""
        excess = self.excess(positions)
        return self.half_ts_weight * barrier_profile(excess)[1] * np.sign(excess)

    def hessian_diagonal(self, positions: np.ndarray) -> np.ndarray:
        """The diagonal of d^2 l^q/dq^2 (it has no other entries), shape (T, 7): Ts w / 2 times
        psi''(|e|), continuous in q (0 at a threshold, Ts w from the onset's end on)."""
        return self.half_ts_weight * barrier_profile(self.excess(positions))[2]


def barrier_profile(excess: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """psi(d), psi'(d), psi''(d) of d = |excess| (module docstring), each of ``excess``'s shape:
    d^3 / (3 s) over the onset 0 <= d <= s = :data:`ONSET`, d^2 - s d + s^2 / 3 beyond."""
    d = np.abs(np.asarray(excess, dtype=float))
    inside = d <= ONSET
    value = np.where(inside, d**3 / (3.0 * ONSET), d * d - ONSET * d + ONSET**2 / 3.0)
    slope = np.where(inside, d * d / ONSET, 2.0 * d - ONSET)
    curvature = np.where(inside, 2.0 * d / ONSET, 2.0)
    return value, slope, curvature
