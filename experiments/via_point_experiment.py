"""The paper's further work: its optimization on a path with via points.

A task of MyBotArmViaPoint-v1 (the paper's p0 and pN by default, 1 to 3 drawn via points) is
optimized from its reference (IK at every via pose, minimum-jerk path through them, computed
torque) by the default iLQR, with the task's via-point term and, for comparison, without it
(w_v = 0: eq. 7 alone, which tracks the reference but no longer insists on the via poses).
:func:`write_via_point_run` saves the metrics (torque change reduction, the error at each via
point and at the end) and the counterparts of Figs. 3 and 4 with the via points marked.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import mujoco
import numpy as np

from mybot.experiments.figures import (
    LabelledTrajectory,
    ViaPointMark,
    plot_paths,
    plot_position_error,
)
from mybot.experiments.paper_experiment import PresetRun, run_preset, write_run
from mybot_env.cost import TrackingCost, trajectory_cost
from mybot_env.envs.mybot_via_point import DEFAULT_VIA_POINT_WEIGHT, MyBotArmViaPointPortableEnv
from mybot_env.kinematics import ArmKinematics
from mybot_env.metrics import position_error_norms
from mybot_env.reference import compute_reference
from mybot_env.task import Task

FIGURES = ("viapoint_fig3_paths.png", "viapoint_fig4_position_error.png")
"""The figures :func:`write_via_point_run` writes (Fig. 3 and Fig. 4 counterparts)."""


def via_point_task(
    seed: int = 0,
    draw_endpoints: bool = False,
    via_point_weight: float = DEFAULT_VIA_POINT_WEIGHT,
) -> Task:
    """The task MyBotArmViaPoint-v1 draws at ``reset(seed=seed)``: the paper's p0 and pN with
    drawn via points, or (``draw_endpoints``) drawn p0 and pN too."""
    env = MyBotArmViaPointPortableEnv(via_point_weight=via_point_weight)
    paper = Task.paper()
    options = (
        {} if draw_endpoints else {"start_pose": paper.start_pose, "target_pose": paper.target_pose}
    )
    env.reset(seed=seed, options=options)
    task = env.task
    env.close()
    return task


def via_point_errors(poses: np.ndarray, task: Task) -> np.ndarray:
    """|p_k[:3] - p_via[:3]| (V,) in m at each via step k of ``task``."""
    return np.array(
        [
            position_error_norms(poses[k : k + 1], point.pose)[0]
            for k, point in zip(task.via_steps, task.via_points, strict=True)
        ]
    )


@dataclass(frozen=True)
class ViaPointRun:
    """The optimization of one via-point task with (``weighted``) and without
    (``unweighted``, w_v = 0) the via-point term."""

    task: Task
    weighted: PresetRun
    unweighted: PresetRun
    kinematics: ArmKinematics

    def columns(self) -> dict[str, tuple[PresetRun, np.ndarray, np.ndarray]]:
        """Per column of the table: its run, states (N+1, 21) and torque rates (N, 7)."""
        w = self.weighted
        return {
            "reference": (w, w.reference.states, w.reference.actions),
            "optimized": (w, w.result.X, w.result.U),
            "optimized, w_v = 0": (
                self.unweighted,
                self.unweighted.result.X,
                self.unweighted.result.U,
            ),
        }

    def metrics(self) -> dict:
        """The content of ``metrics.json``: per column J (with the via-point term of the
        task's w_v), its via-point term, total torque change, its reduction vs the reference,
        the error at each via point and at the end; and the solver's iterations and status."""
        model_kinematics = self.kinematics
        cost = TrackingCost.for_reference(self.weighted.reference)
        before = self.weighted.reference_metrics.torque_change_total
        columns = {}
        for name, (run, states, controls) in self.columns().items():
            terms = trajectory_cost(cost, model_kinematics, states, controls)
            poses, _ = model_kinematics.trajectory(states[:, :7], states[:, 7:14])
            change = float(np.abs(np.diff(states[:, 14:], axis=0)).sum())
            columns[name] = {
                "cost": terms.total,
                "via_point_cost": terms.via_point,
                "torque_change_total": change,
                "torque_change_reduction_pct": 100.0 * (before - change) / before,
                "via_point_errors": via_point_errors(poses, self.task).tolist(),
                "final_position_error": float(
                    position_error_norms(poses[-1:], self.task.target_pose)[0]
                ),
                "iterations": None if name == "reference" else run.result.iterations,
                "status": None if name == "reference" else str(run.result.status),
            }
        return {
            "via_point_weight": self.task.via_point_weight,
            "via_points": [
                {"time": point.time, "pose": point.pose.tolist()} for point in self.task.via_points
            ],
            "start_pose": self.task.start_pose.tolist(),
            "target_pose": self.task.target_pose.tolist(),
            "columns": columns,
        }

    def table(self) -> str:
        """``viapoint.md``: the metrics as a markdown table."""
        columns = self.metrics()["columns"]
        names = list(columns)
        lines = ["| | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]

        def row(label: str, values: list[str]) -> None:
            lines.append(f"| {label} | " + " | ".join(values) + " |")

        row(
            f"cost J, w_v = {self.task.via_point_weight:g} [-]",
            [f"{c['cost']:.6f}" for c in columns.values()],
        )
        row("via-point term [-]", [f"{c['via_point_cost']:.6f}" for c in columns.values()])
        row(
            "total torque change [N m]",
            [f"{c['torque_change_total']:.4f}" for c in columns.values()],
        )
        row(
            "torque change reduction [%]",
            [f"{c['torque_change_reduction_pct']:.1f}" for c in columns.values()],
        )
        for number, point in enumerate(self.task.via_points):
            row(
                f"error at via {number + 1} (t = {point.time:.2f} s) [m]",
                [f"{c['via_point_errors'][number]:.4f}" for c in columns.values()],
            )
        row(
            "final position error [m]",
            [f"{c['final_position_error']:.4f}" for c in columns.values()],
        )
        row(
            "iterations",
            [
                "-" if c["iterations"] is None else f"{c['iterations']} ({c['status']})"
                for c in columns.values()
            ],
        )
        return "\n".join(lines) + "\n"


def run_via_point(
    model: mujoco.MjModel, task: Task, max_iterations: int = 200, progress: bool = True
) -> ViaPointRun:
    """Optimize ``task`` (with via points) with the default iLQR, with and without its
    via-point term, from its reference (eq. 9)."""
    if not task.via_points:
        raise ValueError("run_via_point needs a task with via points (Task.via_points)")
    weighted = run_preset(
        model, compute_reference(model, task), "default", max_iterations, progress=progress
    )
    unweighted_task = replace(task, via_point_weight=0.0)
    unweighted = run_preset(
        model, compute_reference(model, unweighted_task), "default", max_iterations, progress
    )
    return ViaPointRun(task, weighted, unweighted, ArmKinematics(model))


def write_via_point_run(run: ViaPointRun, out: Path) -> list[Path]:
    """Write ``metrics.json``, ``viapoint.md``, ``trajectories.npz`` (of the weighted run)
    and :data:`FIGURES` into ``out``; the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    write_run(run.weighted, out)
    (out / "metrics.json").write_text(json.dumps(run.metrics(), indent=2) + "\n")
    (out / "viapoint.md").write_text(run.table())
    reference = run.weighted.reference
    trajectories = [
        LabelledTrajectory("reference", reference.states, reference.poses),
        LabelledTrajectory("optimized", run.weighted.result.X, run.weighted.optimized_poses),
    ]
    marks = [ViaPointMark(point.time, point.pose) for point in run.task.via_points]
    times = reference.times
    figures = [
        plot_paths(trajectories, times, out / FIGURES[0], via_points=marks),
        plot_position_error(
            trajectories, times, run.task.target_pose, out / FIGURES[1], via_points=marks
        ),
    ]
    return [out / "metrics.json", out / "viapoint.md", out / "trajectories.npz", *figures]
