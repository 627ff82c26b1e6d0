"""``mybot reproduce --out DIR``: the paper's task end to end, with its figures and a table.

IK, reference (Sec. III), DDP under both presets (Sec. IV), then into DIR: metrics.json and
metrics.md (ours beside the paper's figures), fig3_paths.png, fig4_position_error.png,
fig5_torques.png, fig6_snapshots.png, motion.gif and motion.mp4, plus one folder per preset
with its metrics.json and trajectories.npz. Solver times exclude numba's compilation, which
a warm-up measures on a line of its own.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tqdm.auto import tqdm

from mybot.experiments.figures import (
    LabelledTrajectory,
    plot_paths,
    plot_position_error,
    plot_torques,
)
from mybot.experiments.paper_experiment import (
    PAPER_REPORTED,
    PresetRun,
    run_preset,
    warm_up,
    warm_up_line,
    write_run,
)
from mybot_env.model import load_model
from mybot_env.reference import compute_reference
from mybot_env.task import Task

PRESETS = ("paper", "default")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "reproduce",
        help="reproduce the paper's experiment: metrics, Figs. 3-6 and an animation",
        description=__doc__,
    )
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument(
        "--max-iterations",
        type=int,
        default=None,
        help="cap the solver iterations of both presets (a reduced setting for quick checks)",
    )
    parser.add_argument(
        "--no-render",
        action="store_true",
        help="skip fig6_snapshots.png, motion.gif and motion.mp4",
    )
    parser.set_defaults(run=run)


def metrics_table(runs: dict[str, PresetRun]) -> str:
    """The table of metrics.md: reference and each preset's optimum beside the paper's figures.

    Only what a rerun reproduces on any machine; wall times are in :func:`timing_line`.
    """
    reference = next(iter(runs.values())).reference_metrics
    paper = PAPER_REPORTED
    header = "| | reference | " + " | ".join(f"optimized ({p})" for p in runs) + " | paper |"
    lines = [header, "|---" * (len(runs) + 3) + "|"]

    def row(name: str, unit: str, value_of, paper_cell: str, digits: int = 4) -> str:
        values = [value_of(reference)] + [value_of(run.optimized_metrics) for run in runs.values()]
        cells = " | ".join(f"{v:.{digits}f}" for v in values)
        return f"| {name} [{unit}] | {cells} | {paper_cell} |"

    reduction = paper["torque_change_reduction_pct"]
    lines += [
        row("cost J (eq. 7)", "-", lambda m: m.cost, "not reported", 6),
        row("torque-rate term (W3)", "-", lambda m: m.torque_rate_cost, "not reported", 6),
        row(
            "total torque change",
            "N m",
            lambda m: m.torque_change_total,
            f"-{reduction:g} % vs reference",
        ),
        row(
            "final position error",
            "m",
            lambda m: m.final_position_error,
            f"~{paper['final_position_error']:g} (ref.: 0)",
        ),
        row("path length", "m", lambda m: m.path_length, str(paper["path"])),
    ]
    reductions = " | ".join(f"{run.torque_change_reduction_pct:.1f}" for run in runs.values())
    lines.append(f"| torque change reduction [%] | 0 | {reductions} | {reduction:g} |")
    iterations = " | ".join(
        f"{run.result.iterations} ({run.result.status})" for run in runs.values()
    )
    lines.append(f"| iterations | - | {iterations} | {paper['iterations']} |")
    return "\n".join(lines) + "\n"


def metrics_summary(runs: dict[str, PresetRun]) -> str:
    """One sentence of metrics.md: the converged optimum against the paper's figures."""
    optimum = runs["default"]
    error_mm = 1e3 * optimum.optimized_metrics.final_position_error
    return (
        f"With eq. (17)'s weights on our model the converged optimum cuts the total torque "
        f"change by {optimum.torque_change_reduction_pct:.1f} % (paper: "
        f"{PAPER_REPORTED['torque_change_reduction_pct']:g} %) and ends {error_mm:.1f} mm from "
        f"pN (paper: about {PAPER_REPORTED['final_position_error']:g} m).\n"
    )


def timing_line(runs: dict[str, PresetRun], warm_up_seconds: float) -> str:
    """Wall times, which depend on the machine and its load (kept out of the table)."""
    times = ", ".join(f"{preset} {run.wall_time_s:.2f} s" for preset, run in runs.items())
    return f"Solver wall time (machine-dependent): {times}; {warm_up_line(warm_up_seconds)}.\n"


def run(args: argparse.Namespace) -> int:
    if args.max_iterations is not None and args.max_iterations < 1:
        raise ValueError(f"--max-iterations must be at least 1, got {args.max_iterations}")
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    steps = tqdm(total=4 if args.no_render else 5, desc="reproduce", unit="step")

    task = Task.paper()
    model = load_model(timestep=task.timestep)
    steps.set_postfix_str("warm-up")
    warm_up_seconds = warm_up(model, task, PRESETS)
    steps.set_postfix_str("reference")
    reference = compute_reference(model, task)
    steps.update()

    runs: dict[str, PresetRun] = {}
    for preset in PRESETS:
        steps.set_postfix_str(f"DDP {preset}")
        runs[preset] = run_preset(model, reference, preset, args.max_iterations)
        write_run(runs[preset], out / preset)
    steps.update()

    metrics = {preset: run.metrics() for preset, run in runs.items()}
    metrics["paper_reported"] = PAPER_REPORTED
    metrics["warm_up_s"] = warm_up_seconds
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    report = "\n".join(
        (metrics_table(runs), metrics_summary(runs), timing_line(runs, warm_up_seconds))
    )
    (out / "metrics.md").write_text(report)
    steps.update()

    optimized = runs["default"]
    trajectories = [
        LabelledTrajectory("reference", reference.states, reference.poses),
        LabelledTrajectory("optimized", optimized.result.X, optimized.optimized_poses),
    ]
    steps.set_postfix_str("figures")
    plot_paths(trajectories, reference.times, out / "fig3_paths.png")
    plot_position_error(
        trajectories, reference.times, task.target_pose, out / "fig4_position_error.png"
    )
    plot_torques(trajectories, reference.times, out / "fig5_torques.png")
    steps.update()

    if not args.no_render:
        from mybot.experiments.rendering import (
            ArmRenderer,
            animation_frames,
            plot_snapshots,
            write_animation,
            write_video,
        )

        steps.set_postfix_str("rendering")
        renderer = ArmRenderer(model)
        try:
            plot_snapshots(renderer, trajectories, reference.times, out / "fig6_snapshots.png")
            frames = animation_frames(renderer, trajectories, task.timestep)
            write_animation(frames, out / "motion.gif")
            write_video(frames, out / "motion.mp4")
        finally:
            renderer.close()
        steps.update()
    steps.close()
    print(report)
    print(f"wrote {out}")
    return 0
