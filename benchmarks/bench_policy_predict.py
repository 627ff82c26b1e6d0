"""A learned residual policy's ``predict``: SB3's versus the fast numpy path, per call.

Loads a policy directory (``--policy``, default the shipped reach-best) twice, as SB3 acts
with it (:func:`mybot.agents.training.loading.load_trained`, ``model.predict(obs,
deterministic=True)``) and as a benchmark worker does (:class:`mybot.agents.policies.RunPolicy`:
a :class:`mybot.agents.learning.inference.FastResidualPolicy`), records the observations of one
validation reach, and times ``--calls`` calls of each on them, one observation per call and a
batch of ``--batch`` per call (a vector env's step): median and 99th percentile per call, and
SB3's over the fast path's. It also prints the largest difference of the two paths' actions
there. With ``--mpc-tasks N`` (> 0) it then times whole episodes on N validation reaches with
:func:`bench_amortization.time_episode`: the fast path's per-step ``predict`` against the
DDP-MPC expert's per-step re-plan (:func:`bench_amortization.mpc_expert`), after one warm-up
episode each. The threads of numpy's BLAS and torch are as the environment sets them (e.g.
``OPENBLAS_NUM_THREADS=1``). Run from the repository root:
``python benchmarks/bench_policy_predict.py [--policy DIR] [--calls 2000] [--mpc-tasks 2]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
from bench_amortization import mpc_expert, time_episode

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.policies import RunPolicy
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID, split_seeds
from mybot.agents.training.loading import load_trained

ROOT = Path(__file__).resolve().parent.parent


def _per_call(predict: Callable[[np.ndarray], object], inputs: list[np.ndarray]) -> np.ndarray:
    """The seconds of each ``predict(input)`` over ``inputs`` (after 50 untimed calls)."""
    for observation in inputs[:50]:
        predict(observation)
    times = np.empty(len(inputs))
    for k, observation in enumerate(inputs):
        begin = time.perf_counter()
        predict(observation)
        times[k] = time.perf_counter() - begin
    return times


def _reach_observations(policy, env: gym.Env, seed: int) -> np.ndarray:
    """The observations (T, d) of reach ``seed`` with ``policy`` acting."""
    observation, _ = env.reset(seed=seed)
    observations, done = [], False
    while not done:
        observations.append(observation)
        action, _ = policy.predict(observation)
        observation, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
    return np.array(observations)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--policy", type=Path, default=ROOT / "experiments" / "policies" / "reach-best"
    )
    parser.add_argument("--calls", type=int, default=2000, help="timed calls per row")
    parser.add_argument("--batch", type=int, default=16, help="observations per batched call")
    parser.add_argument("--mpc-tasks", type=int, default=0, help="reaches timed against DDP-MPC")
    args = parser.parse_args()

    factory = RunPolicy(args.policy)
    fast, _ = factory()
    sb3 = load_trained(args.policy, device="cpu")
    env = gym.make(TASK_FAMILY_ENV_ID, **factory.env_kwargs())
    seeds = split_seeds("validation", max(1, args.mpc_tasks) + 1)
    observations = _reach_observations(fast, env, seeds[0])
    steps = len(observations)
    singles = [observations[k % steps] for k in range(args.calls)]
    batches = [observations[np.arange(k, k + args.batch) % steps] for k in range(args.calls)]
    difference = np.abs(
        fast.predict(observations)[0] - sb3.predict(observations, deterministic=True)[0]
    ).max()
    print(f"{args.policy.name}: {type(fast).__name__}; {steps} observations of reach {seeds[0]}")
    print(f"largest |fast - SB3| action there: {difference:.2e}")
    print(f"{'call':<22} {'SB3 median':>11} {'p99':>9} {'fast median':>12} {'p99':>9} {'ratio':>7}")
    for label, inputs in (("one observation", singles), (f"batch of {args.batch}", batches)):
        slow = _per_call(lambda o: sb3.predict(o, deterministic=True), inputs)
        quick = _per_call(fast.predict, inputs)
        slow_ms, quick_ms = 1e3 * np.median(slow), 1e3 * np.median(quick)
        print(
            f"{label:<22} {slow_ms:>8.3f} ms {1e3 * np.quantile(slow, 0.99):>6.3f} ms "
            f"{quick_ms:>9.3f} ms {1e3 * np.quantile(quick, 0.99):>6.3f} ms "
            f"{slow_ms / quick_ms:>6.1f}x"
        )
    if args.mpc_tasks > 0:
        mpc = mpc_expert()
        mpc_env = gym.make(TASK_FAMILY_ENV_ID)
        time_episode(mpc, mpc_env, seeds[0])  # compile the kernels once
        policy_steps, replans = [], []
        for seed in seeds[1:]:
            policy_steps += time_episode(fast, env, seed)[1:]
            replans += time_episode(mpc, mpc_env, seed)[1:]
        policy_ms = 1e3 * statistics.median(policy_steps)
        replan_ms = 1e3 * statistics.median(replans)
        print(
            f"per step on {args.mpc_tasks} reaches: fast path {policy_ms:.3f} ms, DDP-MPC "
            f"re-plan {replan_ms:.3f} ms ({replan_ms / policy_ms:.0f}x)"
        )
        mpc.close()
        mpc_env.close()
    env.close()


if __name__ == "__main__":
    main()
