"""``mybot reference --out DIR``: the reference trajectory (Sec. III) to DIR/reference.npz."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mybot_env.model import load_model
from mybot_env.reference import ReferenceTrajectory, compute_reference
from mybot_env.task import Task


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "reference",
        help="compute the paper's reference trajectory (IK, minimum jerk, computed torque)",
        description=__doc__,
    )
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.set_defaults(run=run)


def save_reference(reference: ReferenceTrajectory, path: Path) -> None:
    """Write the reference's arrays (states, actions, poses, pose velocities, times), no pickles."""
    np.savez(
        path,
        states=reference.states,
        actions=reference.actions,
        poses=reference.poses,
        pose_velocities=reference.pose_velocities,
        times=reference.times,
    )


def run(args: argparse.Namespace) -> int:
    task = Task.paper()
    reference = compute_reference(load_model(timestep=task.timestep), task)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "reference.npz"
    save_reference(reference, path)
    final_error = np.linalg.norm(reference.poses[-1, :3] - task.target_pose[:3])
    print(f"reference: N = {task.horizon}, Ts = {task.timestep} s, T = {task.duration} s")
    for name, ik in (("p0", reference.start_ik), ("pN", reference.target_ik)):
        print(f"  IK {name}: {ik.iterations} iterations, posture error {ik.residual:.2e}")
    print(f"  final end-effector position error: {final_error * 1e3:.3f} mm")
    print(
        f"  max |torque| {np.abs(reference.states[:, 14:]).max():.3f} N m, "
        f"max |torque rate| {np.abs(reference.actions).max():.3f} N m/s"
    )
    print(f"wrote {path}")
    return 0
