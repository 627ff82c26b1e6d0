"""Beyond the paper: how W3 trades torque change against reaching the target.

The paper reports one point (-20 % torque change, ~0.05 m final error) and notes that "the
results ... significantly changed depending on the initialization of cost-weighting matrices".
This sweep scales W3 of eq. (17) and solves each problem to convergence with the robust iLQR,
giving the whole trade-off front the paper's point lies near.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from tqdm.auto import tqdm  # noqa: E402

from mybot.optimizers.ddp import DDPOptions, solve  # noqa: E402
from mybot.planning.problem import MyBotProblem  # noqa: E402
from mybot_env.metrics import TrajectoryMetrics, trajectory_metrics  # noqa: E402
from mybot_env.reference import ReferenceTrajectory  # noqa: E402

DEFAULT_SCALES = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)
PAPER_POINT = (20.0, 0.05)  # torque-change reduction [%], final position error [m]


@dataclass(frozen=True)
class SweepPoint:
    """The converged optimum for W3 = scale * eq. (17)'s W3, measured with eq. (17)'s cost."""

    scale: float
    iterations: int
    status: str
    metrics: TrajectoryMetrics
    torque_change_reduction_pct: float


def sweep_torque_rate_weight(
    model: mujoco.MjModel,
    reference: ReferenceTrajectory,
    scales: tuple[float, ...] = DEFAULT_SCALES,
    max_iterations: int = 200,
    progress: bool = True,
) -> list[SweepPoint]:
    """Solve the reference's task for each W3 scale; metrics use the paper's own weights."""
    if not scales or min(scales) <= 0:
        raise ValueError(f"scales must be positive numbers, got {scales!r}")
    weights = reference.task.weights
    paper_problem = MyBotProblem(model, reference)
    target = reference.task.target_pose
    before = trajectory_metrics(
        paper_problem.cost_model,
        paper_problem.kinematics,
        reference.states,
        reference.actions,
        target,
    ).torque_change_total
    points = []
    for scale in tqdm(scales, desc="W3 sweep", unit="solve", disable=not progress):
        scaled = replace(weights, torque_rate=weights.torque_rate * scale)
        problem = MyBotProblem(model, reference, weights=scaled)
        result = solve(
            problem,
            problem.initial_state,
            problem.initial_controls(),
            DDPOptions(max_iterations=max_iterations),
        )
        metrics = trajectory_metrics(
            paper_problem.cost_model, paper_problem.kinematics, result.X, result.U, target
        )
        reduction = 100.0 * (before - metrics.torque_change_total) / before
        points.append(SweepPoint(scale, result.iterations, str(result.status), metrics, reduction))
    return points


def front_summary(points: list[SweepPoint]) -> str:
    """Where the paper's point lies against the front, by linear interpolation between points.

    Needs at least two points whose final error and torque-change reduction both increase
    with the scale (the front's shape); says so when the paper's point is outside the range.
    """
    ordered = sorted(points, key=lambda p: p.scale)
    error = np.array([p.metrics.final_position_error for p in ordered])
    reduction = np.array([p.torque_change_reduction_pct for p in ordered])
    if len(ordered) < 2 or np.any(np.diff(error) <= 0) or np.any(np.diff(reduction) <= 0):
        return "The sweep's points do not form a monotone front; no interpolation.\n"
    paper_reduction, paper_error = PAPER_POINT
    sentences = []
    if error[0] <= paper_error <= error[-1]:
        at_error = np.interp(paper_error, error, reduction)
        sentences.append(
            f"at the paper's final error ({paper_error:g} m) the optimum cuts the torque change "
            f"by {at_error:.1f} % (paper: {paper_reduction:g} %)"
        )
    if reduction[0] <= paper_reduction <= reduction[-1]:
        at_reduction = np.interp(paper_reduction, reduction, error)
        sentences.append(
            f"at the paper's {paper_reduction:g} % it ends {at_reduction:.3f} m from pN "
            f"(paper: {paper_error:g} m)"
        )
    if not sentences:
        return "The paper's point lies outside the swept range.\n"
    return "Linear interpolation along the front: " + "; ".join(sentences) + ".\n"


def write_sweep(points: list[SweepPoint], out: Path) -> None:
    """sweep.csv, sweep.md (table and :func:`front_summary`) and sweep.png (the front with the
    paper's point)."""
    out.mkdir(parents=True, exist_ok=True)
    columns = [
        "w3_scale",
        "torque_change_reduction_pct",
        "final_position_error_m",
        "path_length_m",
        "torque_change_total_Nm",
        "iterations",
        "status",
    ]
    rows = [
        [
            p.scale,
            p.torque_change_reduction_pct,
            p.metrics.final_position_error,
            p.metrics.path_length,
            p.metrics.torque_change_total,
            p.iterations,
            p.status,
        ]
        for p in points
    ]
    with (out / "sweep.csv").open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(columns)
        writer.writerows(rows)
    lines = [
        "| W3 scale | torque change reduction [%] | final position error [m] | path length [m] "
        "| iterations |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {p.scale:g} | {p.torque_change_reduction_pct:.1f} | "
        f"{p.metrics.final_position_error:.4f} | {p.metrics.path_length:.4f} | {p.iterations} |"
        for p in points
    ]
    (out / "sweep.md").write_text("\n".join(lines) + "\n\n" + front_summary(points))

    figure, axes = plt.subplots(figsize=(6.5, 4.5))
    reduction = np.array([p.torque_change_reduction_pct for p in points])
    error = np.array([p.metrics.final_position_error for p in points])
    axes.plot(error, reduction, "o-", label="converged optimum, W3 = scale x eq. (17)")
    for p, x, y in zip(points, error, reduction, strict=True):
        axes.annotate(f"x{p.scale:g}", (x, y), textcoords="offset points", xytext=(5, -10))
    axes.plot(PAPER_POINT[1], PAPER_POINT[0], "r*", markersize=14, label="paper (Sec. V-B)")
    axes.set(
        xlabel="final end-effector position error [m]",
        ylabel="torque change reduction [%]",
        title="Trade-off set by W3",
    )
    axes.grid(alpha=0.3)
    axes.legend(loc="lower right")
    figure.tight_layout()
    figure.savefig(out / "sweep.png", dpi=110)
    plt.close(figure)
