"""Throughput of ``env.step`` against the raw MuJoCo step of the same model, side by side.

Run: ``python benchmarks/bench_env_step.py [--episodes 10] [--repeats 7]``.

Each repeat times, on the same model, whole episodes of N steps of the candidates below, in
turn episode by episode (so that a burst of load on the machine hits all of them alike):

- ``mujoco.mj_step`` alone (the torque rate in ``ctrl``, MuJoCo's RK4 integrating ``act``);
- :func:`mybot_env.dynamics.step` (the env's dynamics, eqs. 15-16);
- ``MyBotArmEnv.step`` (unwrapped: validation, dynamics, kinematics, cost, observation);
- the same through ``gym.make`` (Gymnasium's OrderEnforcing and PassiveEnvChecker wrappers).

Resets are outside the timed blocks; the reported figure is the median over repeats of the
time per step. Two action regimes: uniform in the action box (what a fresh policy sends; the
arm hits its joint limits, so MuJoCo's constraint solver works harder) and the reference's own
torque rates u* (the tracking regime of a trained policy or the DDP expert).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import mujoco
import numpy as np

import mybot_env  # noqa: F401  (registers the ids)
from mybot_env.dynamics import set_state, step
from mybot_env.envs import MyBotArmEnv


def time_episode(
    reset: Callable[[], None], step_once: Callable[[np.ndarray], None], episode: np.ndarray
) -> float:
    """Seconds of one episode (the rows of ``episode`` its actions), the reset excluded."""
    reset()
    start = time.perf_counter()
    for action in episode:
        step_once(action)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-id", default="MyBotArm-v0", help="registered id to time")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per repeat")
    parser.add_argument("--repeats", type=int, default=7, help="interleaved repeats")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    wrapped = gym.make(args.env_id)
    env: MyBotArmEnv = wrapped.unwrapped
    env.reset(seed=args.seed)
    model, horizon = env.model, env.task.horizon
    rng = np.random.default_rng(args.seed)
    shape = (args.episodes, horizon, env.action_space.shape[0])
    regimes = {
        "uniform actions": rng.uniform(-1, 1, shape).astype(np.float32),
        "reference actions": np.broadcast_to(
            env.action_from_torque_rate(env.reference.actions), shape
        ),
    }
    print(
        f"{args.env_id}: {args.repeats} repeats x {args.episodes * horizon} steps "
        f"(N = {horizon}, Ts = {model.opt.timestep} s), median time per step"
    )
    for regime, actions in regimes.items():
        medians = benchmark(wrapped, actions, args.repeats)
        print(regime)
        for name, seconds in medians.items():
            print(f"  {name:26s} {seconds * 1e6:8.2f} us   {1 / seconds:10,.0f} steps/s")
        raw_time = medians["raw mujoco.mj_step"]
        print(
            f"  ratio env.step / raw mj_step: "
            f"{medians['env.step (unwrapped)'] / raw_time:.2f} unwrapped, "
            f"{medians['env.step (gym.make)'] / raw_time:.2f} via gym.make (target: at most 2)"
        )


def benchmark(wrapped: gym.Env, actions: np.ndarray, repeats: int) -> dict[str, float]:
    """Median seconds per step of each candidate, interleaved over ``repeats``."""
    env: MyBotArmEnv = wrapped.unwrapped
    model = env.model
    raw = mujoco.MjData(model)
    torque_rates = actions * env.action_scale

    def raw_reset() -> None:
        mujoco.mj_resetData(model, raw)
        set_state(raw, env.reference.initial_state)

    def raw_step(torque_rate: np.ndarray) -> None:
        raw.ctrl[:] = torque_rate
        mujoco.mj_step(model, raw)

    candidates = {
        "raw mujoco.mj_step": (raw_reset, raw_step, torque_rates),
        "mybot_env.dynamics.step": (raw_reset, lambda u: step(model, raw, u), torque_rates),
        "env.step (unwrapped)": (lambda: env.reset(), env.step, actions),
        "env.step (gym.make)": (lambda: wrapped.reset(), wrapped.step, actions),
    }
    samples: dict[str, list[float]] = {name: [] for name in candidates}
    for _ in range(repeats):
        elapsed = dict.fromkeys(candidates, 0.0)
        for episode in range(len(actions)):
            for name, (reset, step_once, inputs) in candidates.items():
                elapsed[name] += time_episode(reset, step_once, inputs[episode])
        for name, seconds in elapsed.items():
            samples[name].append(seconds / actions[:, :, 0].size)
    return {name: statistics.median(values) for name, values in samples.items()}


if __name__ == "__main__":
    main()
