"""Time to the first action on a new reach, and compute per step: learned policy versus DDP.

For each of ``--tasks`` new MyBotArmReach-v0 targets (validation seeds, never trained on), one
episode per controller, timing every ``predict`` call:

- learned policy: its ``predict`` on one observation (``--policy DIR`` loads a ``mybot train``
  run or a ``mybot distill`` policy, which acts on the reference-residual env its record names;
  without it an untrained PPO policy of the packaged ``ppo.yml`` network size is timed);
- DDP closed loop: the first call plans the whole reach (the default iLQR), later calls apply
  the plan's feedback gains;
- DDP-MPC: as closed loop, then re-planning every step over a 30-step window with one
  warm-started iteration and the nominal plan's cost-to-go (the expert's real-time setting).

"first action" is the first ``predict`` of an episode (the reference of the new target is built
by the env at reset and is not counted); "per step" the median and 99th percentile of the other
calls. The compiled kernels are warmed up on a task outside the timed ones first, so no
compilation is counted. Run from the repository root:
``python benchmarks/bench_amortization.py [--tasks 10] [--policy RUN_DIR]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.expert import DDPExpert
from mybot.agents.task_splits import REACH_ENV_ID, split_seeds


def _untrained_policy(env: gym.Env):
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", env, policy_kwargs={"net_arch": [256, 256]}, device="cpu")


def _time_episode(policy, env: gym.Env, seed: int) -> list[float]:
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
    parser.add_argument("--policy", type=Path, help="a mybot train run or mybot distill policy")
    args = parser.parse_args()

    env = gym.make(REACH_ENV_ID)
    learned_env = env
    if args.policy is not None:
        from mybot.agents.policies import RunPolicy

        factory = RunPolicy(args.policy)
        learned, _ = factory()
        learned_env = gym.make(REACH_ENV_ID, **factory.env_kwargs())
    else:
        learned = _untrained_policy(env)
    controllers = {
        "learned policy": learned,
        "DDP closed loop": DDPExpert(REACH_ENV_ID, mode="closed_loop"),
        "DDP-MPC (H = 30)": DDPExpert(
            REACH_ENV_ID, mode="mpc", replan_every=1, mpc_iterations=1, mpc_horizon=30
        ),
    }
    warm_up = split_seeds("train", 1)[0]
    seeds = split_seeds("validation", args.tasks)
    print(f"{args.tasks} new reaches (validation seeds {seeds[0]}..{seeds[-1]})")
    print(f"{'controller':<18} {'first action ms':>16} {'per step ms':>12} {'p99 ms':>8}")
    for label, policy in controllers.items():
        policy_env = learned_env if policy is learned else env
        _time_episode(policy, policy_env, warm_up)  # compile and load everything once
        first, later = [], []
        for seed in seeds:
            times = _time_episode(policy, policy_env, seed)
            first.append(times[0])
            later += times[1:]
        print(
            f"{label:<18} {1e3 * statistics.median(first):>16.2f} "
            f"{1e3 * statistics.median(later):>12.3f} {1e3 * np.quantile(later, 0.99):>8.3f}"
        )
        if isinstance(policy, DDPExpert):
            policy.close()
    env.close()


if __name__ == "__main__":
    main()
