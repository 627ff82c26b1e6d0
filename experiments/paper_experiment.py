"""The paper's experiment (Sec. V): optimize the reference with DDP and measure both.

One :class:`PresetRun` per solver preset holds the reference, the solver's result and the
metrics of both trajectories; :func:`write_run` saves ``metrics.json`` and
``trajectories.npz``. :func:`warm_up` runs a tiny problem first, so that the compilation of
the numba kernels (once per machine, then loaded from numba's cache) is not counted as solver
time.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np
from tqdm.auto import tqdm

from mybot.optimizers.ddp import DDPOptions, DDPResult, IterationLog, solve
from mybot.planning.presets import preset_options, preset_provider
from mybot.planning.problem import MyBotProblem
from mybot_env.metrics import TrajectoryMetrics, trajectory_metrics
from mybot_env.reference import ReferenceTrajectory, compute_reference
from mybot_env.task import Task

Preset = Literal["paper", "default"]

PAPER_REPORTED = {
    "torque_change_reduction_pct": 20.0,
    "final_position_error": 0.05,
    "iterations": 10,
    "path": "shorter than the reference",
}
"""What the paper reports for its optimized trajectory (Sec. V-B, Table II)."""

PAPER_QUOTES = {
    "torque_change_reduction_pct": "The optimized trajectory decreased the total amount of "
    "torque change by 20 percent.",
    "final_position_error": "However, this value was approximately 0.05 for the optimized "
    "trajectory",
    "iterations": "Table II, DDP: Number of iterations 10",
    "path": "which generated a shorter path compared to the reference trajectory.",
}
"""The sentences of the paper (Sec. V-B, Table II) that :data:`PAPER_REPORTED` transcribes."""

WARM_UP_HORIZON = 5
"""Samples of the tiny problem :func:`warm_up` solves (any horizon compiles the same kernels)."""


@dataclass(frozen=True)
class PresetRun:
    """The reference and its optimization under one preset, with their metrics."""

    preset: str
    method: str
    reference: ReferenceTrajectory
    result: DDPResult
    optimized_poses: np.ndarray
    reference_metrics: TrajectoryMetrics
    optimized_metrics: TrajectoryMetrics
    wall_time_s: float

    @property
    def torque_change_reduction_pct(self) -> float:
        before = self.reference_metrics.torque_change_total
        return 100.0 * (before - self.optimized_metrics.torque_change_total) / before

    def metrics(self) -> dict:
        """The content of ``metrics.json``."""
        return {
            "reference": self.reference_metrics.as_dict(),
            "optimized": self.optimized_metrics.as_dict(),
            "torque_change_reduction_pct": self.torque_change_reduction_pct,
            "iterations": self.result.iterations,
            "status": str(self.result.status),
            "wall_time_s": self.wall_time_s,
            "preset": self.preset,
            "method": self.method,
        }


def solver_options(preset: Preset, max_iterations: int | None = None) -> DDPOptions:
    """The paper preset (10 full-DDP iterations at eps = 0.7) or the robust iLQR default."""
    overrides = {} if max_iterations is None else {"max_iterations": max_iterations}
    return preset_options(preset, **overrides)


def warm_up(
    model: mujoco.MjModel, task: Task, presets: tuple[Preset, ...] = ("paper", "default")
) -> float:
    """Compile (or load from numba's cache) every kernel the presets use; seconds it took.

    Solves the task shortened to :data:`WARM_UP_HORIZON` samples for one iteration with each
    preset. numba compiles on first call, once per machine with ``cache=True``; a run after
    this one measures the solver alone.
    """
    start = time.perf_counter()
    reference = compute_reference(model, replace(task, horizon=WARM_UP_HORIZON))
    for preset in presets:
        run_preset(model, reference, preset, max_iterations=1, progress=False)
    return time.perf_counter() - start


def warm_up_line(seconds: float) -> str:
    """The line reporting :func:`warm_up`'s time, apart from the solver times."""
    return f"numba compilation / cache load (warm-up, excluded from solver times): {seconds:.2f} s"


def run_preset(
    model: mujoco.MjModel,
    reference: ReferenceTrajectory,
    preset: Preset,
    max_iterations: int | None = None,
    progress: bool = True,
) -> PresetRun:
    """Optimize ``reference`` from eq. (9) with ``preset`` and measure both trajectories.

    ``wall_time_s`` of the result is the solve alone; call :func:`warm_up` first so that it
    does not include numba's compilation.
    """
    options = solver_options(preset, max_iterations)
    problem = MyBotProblem(model, reference, provider=preset_provider(model, preset))
    bar = tqdm(
        total=options.max_iterations, desc=f"DDP ({preset})", unit="it", disable=not progress
    )

    def on_iteration(entry: IterationLog) -> None:
        bar.update(1)
        bar.set_postfix(cost=f"{entry.cost:.6g}")

    options.callback = on_iteration
    start = time.perf_counter()
    result = solve(problem, problem.initial_state, problem.initial_controls(), options)
    wall_time = time.perf_counter() - start
    bar.close()

    target = reference.task.target_pose

    def measure(states: np.ndarray, controls: np.ndarray) -> TrajectoryMetrics:
        return trajectory_metrics(problem.cost_model, problem.kinematics, states, controls, target)

    optimized_poses, _ = problem.kinematics.trajectory(result.X[:, :7], result.X[:, 7:14])
    return PresetRun(
        preset=preset,
        method=options.method,
        reference=reference,
        result=result,
        optimized_poses=optimized_poses,
        reference_metrics=measure(reference.states, reference.actions),
        optimized_metrics=measure(result.X, result.U),
        wall_time_s=wall_time,
    )


def write_run(run: PresetRun, out: Path) -> None:
    """Write ``OUT/metrics.json`` and ``OUT/trajectories.npz`` (arrays only, no pickles)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(run.metrics(), indent=2) + "\n")
    np.savez(
        out / "trajectories.npz",
        reference_states=run.reference.states,
        reference_actions=run.reference.actions,
        optimized_states=run.result.X,
        optimized_actions=run.result.U,
        reference_poses=run.reference.poses,
        optimized_poses=run.optimized_poses,
        times=run.reference.times,
    )


def summary_lines(run: PresetRun) -> list[str]:
    """A few human-readable lines comparing reference and optimized trajectories."""
    ref, opt = run.reference_metrics, run.optimized_metrics
    return [
        f"preset {run.preset}: {run.result.iterations} iterations ({run.result.status}) "
        f"in {run.wall_time_s:.2f} s",
        f"  cost J            {ref.cost:.6f} -> {opt.cost:.6f}",
        f"  torque change     {ref.torque_change_total:.4f} -> {opt.torque_change_total:.4f} N m "
        f"({-run.torque_change_reduction_pct:+.1f} %; "
        f"paper: -{PAPER_REPORTED['torque_change_reduction_pct']:g} %)",
        f"  final pos. error  {ref.final_position_error:.4f} -> "
        f"{opt.final_position_error:.4f} m (paper: ~{PAPER_REPORTED['final_position_error']:g} m)",
        f"  path length       {ref.path_length:.4f} -> {opt.path_length:.4f} m",
    ]
