"""Random via-point tasks: do their plans converge, and how close do they pass?

Plans the task of each reset of ``MyBotArmViaPoint-v0`` (one seed per reset: drawn p0, pN and
1 to 3 via points) with ``plan(task=env.unwrapped.task, preset="default")`` and prints

- the solver's status counts (every one should be a convergence status), the seeds that did
  not converge, and the iterations,
- the number of via points per task,
- the torque change reduction versus the reference (median, min, max),
- the position error at the via points and at the end (median, p90, max, in m),
- the replay check: the plan's controls stepped through ``env.step``, minus the return
  against the plan's J (largest relative difference).

Run (tasks in sequence, one process):

    python benchmarks/bench_via_points.py --first-seed 0 --count 50
"""

from __future__ import annotations

import argparse
import statistics
from collections import Counter

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import mybot_env  # noqa: F401  (registers the ids)
from mybot.experiments.via_point_experiment import via_point_errors
from mybot.planning.plan import plan
from mybot_env.metrics import position_error_norms


def _summary(values: list[float]) -> str:
    ordered = sorted(values)
    p90 = ordered[min(len(ordered) - 1, int(0.9 * len(ordered)))]
    return f"median {statistics.median(ordered):.4f}, p90 {p90:.4f}, max {ordered[-1]:.4f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--count", type=int, default=50)
    args = parser.parse_args()
    env = gym.make("mybot_env:MyBotArmViaPoint-v0")
    unwrapped = env.unwrapped
    statuses, iterations, via_counts, failed = Counter(), [], Counter(), []
    reductions, via_errors, final_errors, replay = [], [], [], []
    for seed in tqdm(range(args.first_seed, args.first_seed + args.count), desc="via tasks"):
        env.reset(seed=seed)
        task = unwrapped.task
        result = plan(task=task, preset="default")
        statuses[result.status.value] += 1
        if not result.status.value.startswith("converged"):
            failed.append(seed)
        iterations.append(result.iterations)
        via_counts[len(task.via_points)] += 1
        torque = unwrapped.reference.states[:, 14:]
        before = np.abs(np.diff(torque, axis=0)).sum()
        after = np.abs(np.diff(result.X[:, 14:], axis=0)).sum()
        reductions.append(100 * (before - after) / before)
        poses, _ = unwrapped.kinematics.trajectory(result.X[:, :7], result.X[:, 7:14])
        via_errors += via_point_errors(poses, task).tolist()
        final_errors.append(float(position_error_norms(poses[-1:], task.target_pose)[0]))
        env.reset(seed=seed)
        total = sum(env.step(unwrapped.action_from_torque_rate(u))[1] for u in result.U)
        replay.append(abs(-total - result.cost) / result.cost)
    last = args.first_seed + args.count - 1
    print(f"{args.count} via-point tasks (seeds {args.first_seed}..{last})")
    print("status counts:", dict(statuses), "; not converged: seeds", failed)
    print(
        f"iterations: median {statistics.median(iterations):g}, max {max(iterations)}; "
        f"via points per task: {dict(sorted(via_counts.items()))}"
    )
    print(
        f"torque change reduction vs reference [%]: median {statistics.median(reductions):.1f}, "
        f"min {min(reductions):.1f}, max {max(reductions):.1f}"
    )
    print(f"error at the via points [m] ({len(via_errors)}): {_summary(via_errors)}")
    print(f"final position error [m]: {_summary(final_errors)}")
    print(f"replay |(-return - J) / J|: max {max(replay):.2e}")


if __name__ == "__main__":
    main()
