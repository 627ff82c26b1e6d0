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


VIA_TIME_TOLERANCE = 1e-6
"""How far (in samples) a via time t may be from a sample k Ts and still count as on it."""


@dataclass(frozen=True)
class ViaPoint:
    """A pose [x, y, z, psi, theta, phi] the end effector should pass at ``time`` seconds."""

    time: float
    pose: np.ndarray

    def __post_init__(self) -> None:
        try:
            time = float(self.time)
            pose = np.asarray(self.pose, dtype=float)
        except (TypeError, ValueError) as error:
            raise ValueError(
                f"ViaPoint needs a time in s and 6 numbers, got {self.time!r}, {self.pose!r}"
            ) from error
        if not np.isfinite(time):
            raise ValueError(f"ViaPoint.time must be a finite number of seconds, got {time!r}")
        if pose.shape != (6,) or not np.all(np.isfinite(pose)):
            raise ValueError(
                "ViaPoint.pose must be 6 finite numbers [x, y, z, psi, theta, phi], "
                f"got {self.pose!r}"
            )
        object.__setattr__(self, "time", time)
        object.__setattr__(self, "pose", pose)


@dataclass(frozen=True)
class Task:
    """A point-to-point motion of the end effector and how its reference is built.

    Attributes follow the paper: ``start_pose`` p0 and ``target_pose`` pN (eq. 2, with the
    Z-Y-X Euler convention of :mod:`mybot_env.kinematics`), ``horizon`` N samples of
    ``timestep`` Ts seconds, the weights of eq. (7), the damped-least-squares IK settings
    (eq. 3) and the computed-torque gains (eq. 5). :meth:`paper` is Table II with eq. (17).

    ``ik_nearest_to_seed`` (off in the paper's task) makes each IK of the reference end at the
    posture nearest its seed along the arm's self-motion (:mod:`mybot_env.self_motion`), so
    that the reference does not depend on round-off; off, it is where eq. (3)'s iteration stops.

    ``joint_range_weight`` w (1/rad^2) and ``joint_range_margin`` (rad) set the joint-range term
    that the cost adds to eq. (7) (:mod:`mybot_env.joint_range_cost`): a quadratic barrier
    ``margin`` inside the joint ranges, which keeps plans where MuJoCo's limit constraint does
    not act. It is zero along any trajectory that keeps that clear of the ranges, as the paper
    task's reference and optimum do, so their J is eq. (7)'s; w = 0 turns it off.

    ``via_points`` are poses the motion should pass on its way (the paper's further work): a
    tuple of :class:`ViaPoint` (time, pose), times strictly inside (0, T), strictly increasing
    and on the sample grid (t = k Ts; a time off the grid raises ValueError naming the nearest
    samples, it is never snapped silently). The reference then runs through every via pose
    (:mod:`mybot_env.reference`), and ``via_point_weight`` w_v >= 0 adds to l_k of each via
    step k the term (Ts/2) w_v e_v' W1 e_v, e_v the pose error to the via pose
    (:mod:`mybot_env.cost`). Without via points (the default) or with w_v = 0 the cost is
    today's eq. (7) (plus the joint-range term) exactly.
    """

    start_pose: np.ndarray = field(default_factory=lambda: _array([0.0, 0.1, -0.45, 0, 0, 0]))
    target_pose: np.ndarray = field(default_factory=lambda: _array([0.3, 0.1, 0.0, 0, 0, 0]))
    horizon: int = 200
    timestep: float = 0.01
    weights: CostWeights = field(default_factory=CostWeights)
    ik_damping: float = 0.001
    ik_max_iterations: int = 10_000
    ik_tolerance: float = 1e-6
    ik_nearest_to_seed: bool = False
    kp: float = 100.0
    kv: float = 10.0
    joint_range_weight: float = 100.0
    joint_range_margin: float = 0.05
    via_points: tuple[ViaPoint, ...] = ()
    via_point_weight: float = 0.0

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
        if not isinstance(self.ik_nearest_to_seed, bool | np.bool_):
            raise ValueError(
                f"Task.ik_nearest_to_seed must be True or False, got {self.ik_nearest_to_seed!r}"
            )
        self._check_via_points()

    def _check_via_points(self) -> None:
        if not (np.isfinite(self.via_point_weight) and self.via_point_weight >= 0):
            raise ValueError(
                "Task.via_point_weight must be finite and >= 0 (0 turns the via-point term "
                f"off), got {self.via_point_weight!r}"
            )
        try:
            points = tuple(
                point if isinstance(point, ViaPoint) else ViaPoint(*point)
                for point in self.via_points
            )
        except TypeError as error:
            raise ValueError(
                "Task.via_points must be a sequence of ViaPoint(time, pose) or (time, pose) "
                f"pairs, got {self.via_points!r}"
            ) from error
        object.__setattr__(self, "via_points", points)
        previous = 0
        for number, point in enumerate(points):
            step = point.time / self.timestep
            nearest = round(step)
            if abs(step - nearest) > VIA_TIME_TOLERANCE:
                raise ValueError(
                    f"Task.via_points[{number}].time = {point.time!r} s is not on the sample "
                    f"grid k Ts (Ts = {self.timestep} s); the nearest samples are "
                    f"{np.floor(step) * self.timestep:.6g} s and "
                    f"{np.ceil(step) * self.timestep:.6g} s"
                )
            if not 0 < nearest < self.horizon:
                raise ValueError(
                    f"Task.via_points[{number}].time = {point.time!r} s must lie strictly "
                    f"inside (0, T) = (0, {self.duration:.6g}) s"
                )
            if nearest <= previous and number > 0:
                raise ValueError(
                    f"Task.via_points times must increase strictly, but via point {number} "
                    f"({point.time!r} s) does not come after via point {number - 1}"
                )
            previous = nearest

    @property
    def via_steps(self) -> tuple[int, ...]:
        """The sample index k = t / Ts of each via point, increasing, 0 < k < N."""
        return tuple(round(point.time / self.timestep) for point in self.via_points)

    @property
    def duration(self) -> float:
        """T = N Ts in seconds."""
        return self.horizon * self.timestep

    @classmethod
    def paper(cls) -> Task:
        """The paper's experiment: Table II, eq. (17), p0 and pN of Sec. V-B."""
        return cls()
