"""The paper's figures 3-5 drawn from our trajectories (matplotlib, no display needed)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after selecting the headless backend)
import numpy as np  # noqa: E402

from mybot_env.arm_parameters import JOINT_NAMES  # noqa: E402
from mybot_env.metrics import position_error_norms  # noqa: E402

STYLES = {"reference": dict(color="0.35", linestyle="--"), "optimized": dict(color="C0")}
SHOULDER_AND_ELBOW = (0, 1, 2, 3)  # SHY, SHX, SHZ, ELY: the joints of Fig. 5


@dataclass(frozen=True)
class LabelledTrajectory:
    """A trajectory to plot: states (N+1, 21) and end-effector poses (N+1, 6)."""

    label: str
    states: np.ndarray
    poses: np.ndarray

    def style(self) -> dict:
        return STYLES.get(self.label, {})


def _save(figure: plt.Figure, path: Path) -> Path:
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


def _equal_axes(axes3d, points: np.ndarray) -> None:
    """Same scale on x, y and z, so the path's shape is not distorted."""
    centre = (points.max(axis=0) + points.min(axis=0)) / 2
    half = (points.max(axis=0) - points.min(axis=0)).max() / 2
    for setter, middle in zip(
        (axes3d.set_xlim, axes3d.set_ylim, axes3d.set_zlim), centre, strict=True
    ):
        setter(middle - half, middle + half)
    axes3d.set_box_aspect((1, 1, 1))


@dataclass(frozen=True)
class ViaPointMark:
    """A via point to mark on a figure: its time (s) and pose [x, y, z, psi, theta, phi]."""

    time: float
    pose: np.ndarray


def plot_paths(
    trajectories: Sequence[LabelledTrajectory],
    times: np.ndarray,
    path: Path,
    via_points: Sequence[ViaPointMark] = (),
) -> Path:
    """Fig. 3: the 3-D end-effector path and the joint positions and velocities over time;
    ``via_points`` are marked on the path and as dotted lines at their times."""
    figure = plt.figure(figsize=(13, 7.5))
    grid = figure.add_gridspec(2, 3, width_ratios=[1.3, 1, 1])
    axes3d = figure.add_subplot(grid[:, 0], projection="3d")
    for trajectory in trajectories:
        x, y, z = trajectory.poses[:, :3].T
        axes3d.plot(x, y, z, label=trajectory.label, **trajectory.style())
    first = trajectories[0].poses
    axes3d.scatter(*first[0, :3], color="green", label="p0")
    axes3d.scatter(*first[-1, :3], color="red", label="pN (reference end)")
    if via_points:
        axes3d.scatter(
            *np.array([mark.pose[:3] for mark in via_points]).T,
            color="orange",
            marker="D",
            s=40,
            label="via points",
        )
    axes3d.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title="end-effector path")
    _equal_axes(axes3d, np.vstack([t.poses[:, :3] for t in trajectories]))
    axes3d.legend(loc="upper left")
    panels = [
        (grid[0, 1], 0, "joint position [rad]", (0, 3)),
        (grid[0, 2], 0, "joint position [rad]", (5,)),
        (grid[1, 1], 7, "joint velocity [rad/s]", (0, 3)),
        (grid[1, 2], 7, "joint velocity [rad/s]", (5,)),
    ]
    for cell, offset, ylabel, joints in panels:
        axes = figure.add_subplot(cell)
        for joint in joints:
            for trajectory in trajectories:
                style = trajectory.style() | {"color": f"C{joint}"}
                axes.plot(
                    times,
                    trajectory.states[:, offset + joint],
                    label=f"{JOINT_NAMES[joint]} {trajectory.label}",
                    **style,
                )
        for mark in via_points:
            axes.axvline(mark.time, color="orange", linestyle=":", linewidth=1)
        axes.set(xlabel="time [s]", ylabel=ylabel)
        axes.legend(fontsize=7)
        axes.grid(alpha=0.3)
    figure.suptitle("Fig. 3: reference (dashed) and optimized trajectories")
    return _save(figure, path)


def plot_position_error(
    trajectories: Sequence[LabelledTrajectory],
    times: np.ndarray,
    target_pose: np.ndarray,
    path: Path,
    via_points: Sequence[ViaPointMark] = (),
) -> Path:
    """Fig. 4: the norm of the end-effector position error to the target pN over time; with
    ``via_points`` a second panel shows the distance to each via position, marked at its
    time (where the path should pass it)."""
    if not via_points:
        figure, axes = plt.subplots(figsize=(7, 4.2))
    else:
        figure, (axes, via_axes) = plt.subplots(1, 2, figsize=(13, 4.2))
        for number, mark in enumerate(via_points, start=1):
            k = int(np.argmin(np.abs(times - mark.time)))
            for trajectory in trajectories:
                error = position_error_norms(trajectory.poses, mark.pose)
                style = trajectory.style() | {"color": f"C{number}"}
                via_axes.plot(times, error, linewidth=1, **style)
                via_axes.scatter(
                    times[k],
                    error[k],
                    color=f"C{number}",
                    marker="o" if trajectory.label == "optimized" else "x",
                    label=f"via {number}, {trajectory.label}: {error[k]:.4f} m",
                    zorder=3,
                )
            axes.axvline(mark.time, color="orange", linestyle=":", linewidth=1)
        via_axes.set(
            xlabel="time [s]",
            ylabel="|p - p_via| [m]",
            title="distance to each via position (dot: at its time)",
        )
        via_axes.legend(fontsize=7)
        via_axes.grid(alpha=0.3)
    for trajectory in trajectories:
        error = position_error_norms(trajectory.poses, target_pose)
        axes.plot(
            times,
            error,
            label=f"{trajectory.label} (final {error[-1]:.3f} m)",
            **trajectory.style(),
        )
    axes.set(xlabel="time [s]", ylabel="|p - pN| [m]", title="Fig. 4: position error norm")
    axes.legend()
    axes.grid(alpha=0.3)
    return _save(figure, path)


def plot_torques(trajectories: Sequence[LabelledTrajectory], times: np.ndarray, path: Path) -> Path:
    """Fig. 5: joint torques of the shoulder and elbow joints over time."""
    figure, grid = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for axes, joint in zip(grid.ravel(), SHOULDER_AND_ELBOW, strict=True):
        for trajectory in trajectories:
            axes.plot(
                times,
                trajectory.states[:, 14 + joint],
                label=trajectory.label,
                **trajectory.style(),
            )
        axes.set(title=JOINT_NAMES[joint], ylabel="torque [N m]")
        axes.grid(alpha=0.3)
    for axes in grid[1]:
        axes.set_xlabel("time [s]")
    grid[0, 0].legend()
    figure.suptitle("Fig. 5: joint torques")
    return _save(figure, path)
