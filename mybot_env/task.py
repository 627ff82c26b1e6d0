"""The task: start and target postures, horizon, and every parameter of Table II and eq. (17)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _array(values: list[float]) -> np.ndarray:
    return np.array(values, dtype=float)


@dataclass(frozen=True)
class CostWeights:
    """Diagonals of the cost-weighting matrices of eq. (7); defaults are eq. (17).

    ``pose`` is W1 (on [x, y, z, psi, theta, phi] errors), ``velocity`` is W2 (on [v, omega]
    errors) and ``torque_rate`` is W3 (on u = taudot).
    """

    pose: np.ndarray = field(default_factory=lambda: _array([10.0] * 3 + [0.1] * 3))
    velocity: np.ndarray = field(default_factory=lambda: _array([1.0] * 3 + [0.1] * 3))
    torque_rate: np.ndarray = field(default_factory=lambda: _array([0.001] * 7))

    def __post_init__(self) -> None:
        for name, size in (("pose", 6), ("velocity", 6), ("torque_rate", 7)):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (size,) or not np.all(np.isfinite(value)) or np.any(value < 0):
                raise ValueError(
                    f"CostWeights.{name} must be {size} finite non-negative numbers "
                    f"(the diagonal of W), got {getattr(self, name)!r}"
                )
            object.__setattr__(self, name, value)


@dataclass(frozen=True)
class Task:
    """A point-to-point motion of the end effector and how its reference is built.

    Attributes follow the paper: ``start_pose`` p0 and ``target_pose`` pN (eq. 2, with the
    Z-Y-X Euler convention of :mod:`mybot_env.kinematics`), ``horizon`` N samples of
    ``timestep`` Ts seconds, the weights of eq. (7), the damped-least-squares IK settings
    (eq. 3) and the computed-torque gains (eq. 5). :meth:`paper` is Table II with eq. (17).

    ``joint_range_weight`` w (1/rad^2) and ``joint_range_margin`` (rad) set the joint-range term
    that the cost adds to eq. (7) (:mod:`mybot_env.joint_range_cost`): a quadratic barrier
    ``margin`` inside the joint ranges, which keeps plans where MuJoCo's limit constraint does
    not act. It is zero along any trajectory that keeps that clear of the ranges, as the paper
    task's reference and optimum do, so their J is eq. (7)'s; w = 0 turns it off.
    """

    start_pose: np.ndarray = field(default_factory=lambda: _array([0.0, 0.1, -0.45, 0, 0, 0]))
    target_pose: np.ndarray = field(default_factory=lambda: _array([0.3, 0.1, 0.0, 0, 0, 0]))
    horizon: int = 200
    timestep: float = 0.01
    weights: CostWeights = field(default_factory=CostWeights)
    ik_damping: float = 0.001
    ik_max_iterations: int = 10_000
    ik_tolerance: float = 1e-6
    kp: float = 100.0
    kv: float = 10.0
    joint_range_weight: float = 100.0
    joint_range_margin: float = 0.05

    def __post_init__(self) -> None:
        for name in ("start_pose", "target_pose"):
            pose = np.asarray(getattr(self, name), dtype=float)
            if pose.shape != (6,) or not np.all(np.isfinite(pose)):
                raise ValueError(
                    f"Task.{name} must be 6 finite numbers [x, y, z, psi, theta, phi], "
                    f"got {getattr(self, name)!r}"
                )
            object.__setattr__(self, name, pose)
        if not (isinstance(self.horizon, int | np.integer) and self.horizon >= 1):
            raise ValueError(f"Task.horizon must be a positive integer, got {self.horizon!r}")
        for name in ("timestep", "ik_damping", "ik_tolerance", "kp", "kv"):
            if not getattr(self, name) > 0:
                raise ValueError(f"Task.{name} must be positive, got {getattr(self, name)!r}")
        for name in ("joint_range_weight", "joint_range_margin"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(
                    f"Task.{name} must be finite and >= 0 (0 turns the joint-range term off), "
                    f"got {value!r}"
                )

    @property
    def duration(self) -> float:
        """T = N Ts in seconds."""
        return self.horizon * self.timestep

    @classmethod
    def paper(cls) -> Task:
        """The paper's experiment: Table II, eq. (17), p0 and pN of Sec. V-B."""
        return cls()
