"""Time to the first action on a new reach, and compute per step: learned policy versus DDP.

For each of ``--tasks`` new targets of the task family, MyBotArmReach-v1 (validation seeds,
never trained on), one episode per controller, timing every ``predict`` call:

- learned policy: its ``predict`` on one observation (``--policy DIR [DIR ...]`` loads
  ``mybot train`` runs or ``mybot distill`` / ``mybot ensemble`` policies as a benchmark worker
  does, :class:`mybot.agents.policies.RunPolicy`: a residual policy as its fast numpy path, each
  acting on the reference-residual env its record names; without it an untrained PPO policy of
  the packaged ``ppo.yml`` network size is timed);
- DDP closed loop: the first call plans the whole reach (the default iLQR), later calls apply
  the plan's feedback gains;
- DDP-MPC: as closed loop, then re-planning every step over a 30-step window with one
  warm-started iteration and the nominal plan's cost-to-go (the expert's real-time setting).

"first action" is the first ``predict`` of an episode (the reference of the new target is built
by the env at reset and is not counted); "per step" the median and 99th percentile of the other
calls. The compiled kernels are warmed up on a task outside the timed ones first, so no
compilation is counted. With ``--out DIR`` the rows are also written to
``DIR/amortization.json``, which the README's table is drawn from. Run from the repository root:
``python benchmarks/bench_amortization.py [--tasks 10] [--policy RUN_DIR ...] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.expert import DDPExpert
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID, split_seeds


def _untrained_policy(env: gym.Env):
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", env, policy_kwargs={"net_arch": [256, 256]}, device="cpu")


def mpc_expert() -> DDPExpert:
    """The DDP-MPC expert in its real-time setting (module docstring)."""
    return DDPExpert(
        TASK_FAMILY_ENV_ID, mode="mpc", replan_every=1, mpc_iterations=1, mpc_horizon=30
    )


def time_episode(policy, env: gym.Env, seed: int) -> list[float]:
    """The seconds of each ``predict`` call of ``policy`` over reach ``seed`` on ``env``."""
    observation, _ = env.reset(seed=seed)
    times, done, start = [], False, True
    while not done:
        begin = time.perf_counter()
        action, _ = policy.predict(observation, episode_start=np.array([start]))
        times.append(time.perf_counter() - begin)
        observation, _, terminated, truncated, _ = env.step(np.asarray(action).reshape(-1))
        done, start = terminated or truncated, False
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", type=int, default=10, help="new targets (validation seeds)")
    parser.add_argument(
        "--policy", type=Path, nargs="+", help="mybot train runs or mybot distill policies"
    )
    parser.add_argument("--out", type=Path, help="also write DIR/amortization.json")
    args = parser.parse_args()

    env = gym.make(TASK_FAMILY_ENV_ID)
    controllers: dict[str, tuple[object, gym.Env]] = {}
    if args.policy:
        from mybot.agents.policies import RunPolicy

        for directory in args.policy:
            factory = RunPolicy(directory)
            learned, _ = factory()
            learned_env = gym.make(TASK_FAMILY_ENV_ID, **factory.env_kwargs())
            controllers[f"learned policy ({directory.name})"] = (learned, learned_env)
    else:
        controllers["learned policy (untrained PPO)"] = (_untrained_policy(env), env)
    controllers["DDP closed loop"] = (DDPExpert(TASK_FAMILY_ENV_ID, mode="closed_loop"), env)
    controllers["DDP-MPC (H = 30)"] = (mpc_expert(), env)
    warm_up = split_seeds("train", 1)[0]
    seeds = split_seeds("validation", args.tasks)
    print(f"{args.tasks} new reaches (validation seeds {seeds[0]}..{seeds[-1]})")
    print(f"{'controller':<34} {'first action ms':>16} {'per step ms':>12} {'p99 ms':>8}")
    rows = []
    for label, (policy, policy_env) in controllers.items():
        time_episode(policy, policy_env, warm_up)  # compile and load everything once
        first, later = [], []
        for seed in tqdm(seeds, desc=label, unit="reach", leave=False):
            times = time_episode(policy, policy_env, seed)
            first.append(times[0])
            later += times[1:]
        row = {
            "controller": label,
            "first_action_ms": 1e3 * statistics.median(first),
            "per_step_median_ms": 1e3 * statistics.median(later),
            "per_step_p99_ms": 1e3 * float(np.quantile(later, 0.99)),
        }
        rows.append(row)
        print(
            f"{label:<34} {row['first_action_ms']:>16.2f} "
            f"{row['per_step_median_ms']:>12.3f} {row['per_step_p99_ms']:>8.3f}"
        )
        if isinstance(policy, DDPExpert):
            policy.close()
    for policy_env in {policy_env for _, policy_env in controllers.values()}:
        policy_env.close()
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        record = {
            "tasks": args.tasks,
            "seeds": seeds,
            "machine": f"{platform.processor() or platform.machine()}, {platform.system()}",
            "rows": rows,
        }
        path = args.out / "amortization.json"
        path.write_text(json.dumps(record, indent=1) + "\n")
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
